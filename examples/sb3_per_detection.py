"""PPO from stable-baselines3 with the per-detection policy on the synthetic env, against the
constant covariance on held-out seeds.

    .venv/bin/python examples/sb3_per_detection.py [--timesteps 20000] [--num-envs 4]

- the env: ``gym.make("trackenv/CoopTrack-v0")`` (synthetic, ``data_seed`` 0, train split), whose
  registered spaces are the same on every split: the model trained on it runs unchanged on the
  test split and on other data seeds;
- the policy: :class:`trackenv.policy.sb3_detection.DetectionActorCriticPolicy`: one shared MLP
  per detection (padding never enters), each detection's own action, a critic on the masked
  pooling; its last layer starts at zero, so the untrained policy is the constant covariance;
- the credit (:class:`DetectionCreditPPO`, SB3's PPO with its ``train`` replaced): each
  detection's own reward (``detection_reward="error"``: minus the error of the track it updated,
  from ``info``) against the policy's per-detection baseline, ``A_d = r_d - V_d`` standardised
  over the scored detections, and the clipped surrogate on each detection's log-probability,
  averaged over the scored detections. SB3's PPO as it is (one reward per frame, GAE) runs too
  (``--credit frame``), but its held-out AMOTA did not rise above the constant's in 4,000 steps
  (as the frame-credit row of ``docs/ablations.md``, 60 iterations): the gradient of each of the
  ``C x D x 10`` action values drowns in the noise of the others;
- the iteration kept: the best AMOTA on a held-out *train-split* seed (``--val-seed``, checked
  every ``--eval-every`` timesteps; the constant covariance, timestep 0, is a candidate), never
  on the reported seeds;
- reported: AMOTA (reference protocol, :func:`trackenv.envs.torchrl_env.evaluate_policy`, the
  package's evaluation) of the kept policy and of the constant covariance (zero action) on the
  test split of each ``--test-seeds`` seed, both on the same sequences.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnvWrapper

import trackenv.envs  # noqa: F401  (registers the ids)
from trackenv.envs.torchrl_env import evaluate_policy
from trackenv.policy.detection_sets import masked_average
from trackenv.policy.sb3_detection import DetectionActorCriticPolicy

ENV_ID = "trackenv/CoopTrack-v0"


class _DetectionRewards(VecEnvWrapper):
    """Records each step's ``info["detection_reward"]`` and ``["detection_scored"]`` ``(n_envs,
    C * D)`` (the frame just tracked; a truncating step's info is its own)."""

    def __init__(self, venv, store: list):
        super().__init__(venv)
        self.store = store

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self.store.append([np.stack([i[k].reshape(-1) for i in infos])
                           for k in ("detection_reward", "detection_scored")])
        return obs, rewards, dones, infos


class DetectionCreditPPO(PPO):
    """PPO with per-detection credit (module docstring): ``collect_rollouts`` also keeps the
    detection rewards; ``train`` runs ``n_epochs`` passes of minibatches of the clipped surrogate
    ``min(r_d A_d, clip(r_d, 1 - eps, 1 + eps) A_d)`` (``r_d`` the ratio of detection ``d``'s
    probabilities) and the baseline's squared error ``(V_d - r_d)^2``, both averaged over the
    scored detections."""

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps) -> bool:
        self._detections: list = []
        return super().collect_rollouts(_DetectionRewards(env, self._detections), callback,
                                        rollout_buffer, n_rollout_steps)

    def _flat_rollout(self):
        """Observations, actions, rewards and scored flags of the rollout, ``(steps * envs,
        ...)`` tensors (step-major, as the buffer)."""
        buf, dev = self.rollout_buffer, self.device
        flat = lambda a: torch.as_tensor(a.reshape((-1,) + a.shape[2:]), device=dev)  # noqa: E731
        obs = {k: flat(v) for k, v in buf.observations.items()}
        reward, scored = (flat(np.stack([step[i] for step in self._detections]))
                          for i in (0, 1))
        return obs, flat(buf.actions), reward.float(), scored.bool()

    def train(self) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        eps = self.clip_range(self._current_progress_remaining)
        obs, actions, reward, scored = self._flat_rollout()
        with torch.no_grad():  # the collecting policy: not updated yet
            old = self.policy.get_distribution(obs).log_prob_per_detection(actions)
            a = reward - self.policy.detection_values(obs)
        mean = masked_average(a, scored)
        advantage = torch.where(scored, (a - mean) / (masked_average((a - mean) ** 2, scored)
                                                      .sqrt() + 1e-8), 0.0)
        for _ in range(self.n_epochs):
            for idx in torch.randperm(len(actions)).split(self.batch_size):
                part = {k: v[idx] for k, v in obs.items()}
                ratio = torch.exp(self.policy.get_distribution(part)
                                  .log_prob_per_detection(actions[idx]) - old[idx])
                surrogate = torch.min(ratio * advantage[idx],
                                      ratio.clamp(1 - eps, 1 + eps) * advantage[idx])
                value = self.policy.detection_values(part)
                loss = (-masked_average(surrogate, scored[idx])
                        + self.vf_coef * masked_average((value - reward[idx]) ** 2, scored[idx]))
                self.policy.optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
        self._n_updates += self.n_epochs


def sb3_actor(model, space):
    """``model.predict`` (deterministic) as the TensorDict actor the package's evaluation runs:
    the observation's space keys as numpy, the action back in the observation's dtype."""

    def actor(td):
        obs = {k: td[k].numpy().astype(space[k].dtype, copy=False) for k in space.spaces}
        action, _ = model.predict(obs, deterministic=True)
        td["action"] = torch.as_tensor(action, dtype=td["score"].dtype)
        return td

    return actor


def zero_actor(td):
    """The constant covariance: every residual 0."""
    td["action"] = torch.zeros(td["det_mask"].shape + (10,), dtype=td["score"].dtype)
    return td


def amota(actor, config, seed: int, split: str) -> float:
    """AMOTA (%) of ``actor`` on the synthetic ``split`` of data seed ``seed`` (whole
    sequences)."""
    return 100 * evaluate_policy(actor, None, split=split, data_seed=seed, config=config)["AMOTA"]


def train(args, config, space) -> tuple[dict | None, list, PPO]:
    """PPO in chunks of ``eval_every`` timesteps; the policy weights with the best held-out
    train-split AMOTA (None: the constant covariance stayed best), the validation curve and the
    model."""
    env = make_vec_env(ENV_ID, n_envs=args.num_envs, seed=args.seed,
                       env_kwargs={"window": args.window, "use_bev": args.bev,
                                   "detection_reward": "error"})
    algorithm = DetectionCreditPPO if args.credit == "detection" else PPO
    model = algorithm(DetectionActorCriticPolicy, env, n_steps=args.n_steps,
                batch_size=args.n_steps * args.num_envs // 4, n_epochs=4,
                learning_rate=args.lr, gamma=0.9, gae_lambda=0.9, seed=args.seed,
                policy_kwargs={"features_extractor_kwargs": {"use_bev": args.bev}})
    best = amota(zero_actor, config, args.val_seed, "train")
    curve, kept = [(0, best)], None
    print(f"timestep 0 (constant covariance): held-out train AMOTA {best:.2f}", flush=True)
    while model.num_timesteps < args.timesteps:
        model.learn(args.eval_every, reset_num_timesteps=False)
        value = amota(sb3_actor(model, space), config, args.val_seed, "train")
        curve.append((model.num_timesteps, value))
        print(f"timestep {model.num_timesteps}: held-out train AMOTA {value:.2f}", flush=True)
        if value > best:
            best, kept = value, {k: v.clone() for k, v in model.policy.state_dict().items()}
    env.close()
    return kept, curve, model


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=20000)
    parser.add_argument("--eval-every", type=int, default=4000)
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--n-steps", type=int, default=100, help="PPO steps per env and update")
    parser.add_argument("--window", type=int, default=10)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--bev", action=argparse.BooleanOptionalAction, default=False,
                        help="feed the BEV crops to the per-detection MLP")
    parser.add_argument("--credit", choices=("detection", "frame"), default="detection",
                        help="per-detection rewards (DetectionCreditPPO) or SB3's PPO as it is")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--val-seed", type=int, default=1, help="held-out train-split seed")
    parser.add_argument("--test-seeds", type=int, nargs="+", default=[1000, 1001])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    probe = gym.make(ENV_ID, window=args.window, use_bev=args.bev)
    config, space = probe.unwrapped.config, probe.observation_space
    kept, curve, model = train(args, config, space)
    if kept is not None:
        model.policy.load_state_dict(kept)
    learned = sb3_actor(model, space) if kept is not None else zero_actor
    rows = {s: (amota(zero_actor, config, s, "test"), amota(learned, config, s, "test"))
            for s in args.test_seeds}
    print(f"kept: timestep {max(curve, key=lambda c: c[1])[0]} (best held-out train AMOTA)")
    print("test seed | constant AMOTA | PPO per-detection AMOTA")
    for s, (const, ppo) in rows.items():
        print(f"{s:9d} | {const:14.2f} | {ppo:.2f}")
    mean = np.mean([r for r in rows.values()], axis=0)
    print(f"     mean | {mean[0]:14.2f} | {mean[1]:.2f}")
    return {"curve": curve, "test": rows, "constant": float(mean[0]), "learned": float(mean[1])}


if __name__ == "__main__":
    main()

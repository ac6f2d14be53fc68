"""The multi-agent sending env (every CAV but the receiver an agent choosing what to send;
:mod:`trackenv.envs.send_env`) under PettingZoo's factory convention: ``parallel_env(**kwargs)``
gives a ``pettingzoo.ParallelEnv`` (:class:`trackenv.envs.multiagent_pz.SendParallelEnv`);
:class:`trackenv.envs.multiagent_torchrl.SendEnv` is its natively batched TorchRL form (imported
on first use, so that PettingZoo users do not load torchrl).

```python
from trackenv.multiagent import parallel_env, SendEnv
env = parallel_env(window=10, byte_price=1e-3)           # synthetic data by default
env = parallel_env(data_root="../shared/data/v2v4real")  # V2V4Real train
```
"""

from trackenv.envs.multiagent_pz import SendParallelEnv, parallel_env

__all__ = ["parallel_env", "SendParallelEnv", "SendEnv"]  # noqa: F822 (SendEnv: __getattr__)


def __getattr__(name: str):
    if name == "SendEnv":
        from trackenv.envs.multiagent_torchrl import SendEnv

        return SendEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

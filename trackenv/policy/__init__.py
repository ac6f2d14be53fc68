"""Policies that act in the envs: the covariance network (:mod:`.covariance_network`), the
track life-cycle network (:mod:`.lifecycle_network`), the checks of a policy file before anything
is built (:mod:`.policy_files`) and the loading of any actor a user brings (:mod:`.actors`:
trackenv checkpoints, TorchScript files, ``--policy-module`` factories)."""

from trackenv.policy.covariance_network import (
    ACTION_DIM,
    CovarianceNet,
    CovarianceNetConfig,
    MaskedNormal,
    MaskedTanhNormal,
    covariance_module,
    gaussian_policy,
    load_policy,
    save_policy,
)
from trackenv.policy.policy_files import describe_load_error

__all__ = ["ACTION_DIM", "CovarianceNetConfig", "CovarianceNet", "MaskedNormal",
           "MaskedTanhNormal", "covariance_module", "gaussian_policy", "save_policy",
           "load_policy", "describe_load_error"]

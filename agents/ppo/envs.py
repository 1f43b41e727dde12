"""Import shim: this module moved to :mod:`agents.ppo.train_env` (its name shadowed the top-level ``envs``).

Kept so that code and pickles naming ``agents.ppo.envs`` keep working; new code imports ``agents.ppo.train_env``.
"""

from .train_env import (  # noqa: F401
    FORKSERVER_PRELOAD,
    HIGHWAY_TARGET_SPEEDS,
    __all__,  # noqa: F401
    _EnvFn,
    env_config,
    has_junction,
    make_env,
    make_train_env,
    make_vec_env,
)

"""Import shim: this module moved to :mod:`agents.ppo.training_grid` (a look-alike of ``agents.study.grid``).

Kept so that code and pickled Ray jobs naming ``agents.ppo.grid`` keep working; new code imports
``agents.ppo.training_grid``.
"""

from .training_grid import GRID_BACKENDS, __all__, grid_configs, train_grid, train_one  # noqa: F401

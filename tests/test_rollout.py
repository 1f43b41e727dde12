"""The episode recorder: objects keyed on simvis_id, decisions and frames counted right."""

import numpy as np
import pytest

from agents import metrics
from agents.ppo import env_config, make_env
from agents.rollout import record_episode
from envs.vehicles import set_simvis_id, set_size, simvis_id


class RespawnAtStep:
    """IDLE driver that, before its decision ``at``, turns one road vehicle into a *new* vehicle: a new simvis_id,
    a 12 m truck size, 30 m further on -- in the same Python object.

    That is what CPython does when the intersection removes a vehicle and spawns another: the new object may get
    the freed address, so ``id(obj)`` is the same while the vehicle is not. A recorder keyed on ``id(obj)`` gives
    the newcomer the departed vehicle's log id and size."""

    NEW_ID = 9_999

    def __init__(self, env, at: int = 2) -> None:
        self.env, self.at, self.k = env, at, 0
        self.old_id = None

    def __call__(self, obs) -> int:
        u = self.env.unwrapped
        if self.k == self.at:
            v = next(o for o in u.road.vehicles if o is not u.vehicle)
            self.old_id = simvis_id(v)
            set_simvis_id(v, self.NEW_ID)
            set_size(v, 12.0, 2.5, 3.5, "truck")
            v.position = np.asarray(v.position, float) + [30.0, 0.0]
            u.simvis_refresh()
        self.k += 1
        return u.action_type.actions_indexes["IDLE"]


def test_new_vehicle_in_a_reused_object_gets_its_own_id_and_size():
    env = make_env("simvis/merge-v0", env_config("simvis/merge-v0", "on", "occluded"))
    pol = RespawnAtStep(env, at=2)
    log = record_episode(env, pol, seed=0)
    env.close()
    ids = log.ids.tolist()
    assert RespawnAtStep.NEW_ID in ids, "the respawned vehicle was logged under the departed one's id"
    new, old = ids.index(RespawnAtStep.NEW_ID), ids.index(pol.old_id)
    assert tuple(log.size[new]) == (12.0, 2.5) and tuple(log.size[old]) != (12.0, 2.5)
    frame = int(log.decisions[2])  # the respawn happened right before this decision, on this frame's state
    assert not log.present[frame + 1:, old].any() and log.present[frame + 1:, new].all()
    assert log.present[:frame + 1, old].all()


@pytest.mark.parametrize("env_id", ["simvis/merge-v0", "simvis/intersection-v0"])
def test_frames_decisions_and_duration(env_id):
    env = make_env(env_id, env_config(env_id, "on", "occluded"))
    u = env.unwrapped
    idle = u.action_type.actions_indexes["IDLE"]
    log = record_episode(env, lambda obs: idle, seed=1)
    per_step = int(u.config["simulation_frequency"] // u.config["policy_frequency"])
    env.close()
    steps = log.meta["steps"]
    assert log.n_frames == 1 + steps * per_step  # the reset frame, then every simulated frame
    np.testing.assert_array_equal(log.decisions, np.arange(steps) * per_step)
    row = metrics.episode_metrics(log)
    assert row["duration"] == pytest.approx(steps / u.config["policy_frequency"])
    assert row["outcome"] in metrics.OUTCOMES


def test_bare_highway_env_is_refused():
    import gymnasium as gym
    import highway_env  # noqa: F401

    env = gym.make("merge-v0")
    with pytest.raises(ValueError, match="simvis env"):
        record_episode(env, lambda obs: 1, seed=0)
    env.close()


def test_collision_partner_from_info():
    from agents.rollout import collision_partner

    assert collision_partner({"collision_id": 7}) == 7
    assert collision_partner({"collision_id": -1}) is None
    assert collision_partner({}) is None


def test_crash_partner_is_logged():
    """Full throttle into the intersection: seed 4 crashes into a crossing car; the log names it."""
    env = make_env("simvis/intersection-v0", env_config("simvis/intersection-v0", "on", "occluded"))
    faster = env.unwrapped.action_type.actions_indexes["FASTER"]
    log = record_episode(env, lambda obs: faster, seed=4)
    env.close()
    assert log.crashed.any() and log.partner is not None and log.partner in log.ids.tolist()
    row = metrics.episode_metrics(log)
    assert row["outcome"] == "crash" and row["partner_known"] is True and row["lad_status"] != "unknown_partner"


def test_cutout_roles_and_lane_changes_are_logged():
    """The cut-out names its lead and its first stopped car. Keeping the lane at constant speed runs into the
    stopped car once the lead has cut out (a crash with the ``hazard``, no lane change); one LANE_LEFT at the first
    decision crosses into the left lane within the first 1.5 s and never meets it."""
    env = make_env("simvis/cutout-v0", env_config("simvis/cutout-v0", "off", "oracle"))
    a = env.unwrapped.action_type.actions_indexes
    idle = record_episode(env, lambda obs: a["IDLE"], seed=3)
    info_roles = {int(env.unwrapped.scenario["lead_id"]): "lead", int(env.unwrapped.scenario["hazard_id"]): "hazard"}
    steps = iter(range(10_000))
    left = record_episode(env, lambda obs: a["LANE_LEFT"] if next(steps) == 0 else a["IDLE"], seed=3)
    env.close()
    assert idle.roles == info_roles and left.roles == info_roles
    row = metrics.episode_metrics(idle)
    assert row["collided"] and row["partner_role"] == "hazard"
    assert row["lane_changes"] == 0 and row["first_lane_change_time"] is None
    row = metrics.episode_metrics(left)
    assert row["partner_role"] != "hazard" and row["lane_changes"] == 1
    assert 0.0 < row["first_lane_change_time"] < 1.5

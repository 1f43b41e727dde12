"""``info["vehicles"]``: a per-object table of the step, as one read-only mapping of equal-length arrays.

It is a :class:`collections.abc.Mapping`, not a ``dict``: gymnasium's vector envs stack ``dict`` entries key by
key across sub-envs and fail when the sub-envs see different numbers of vehicles; any other object is kept
whole, one per sub-env, in an object array. So ``infos["vehicles"][k]["id"]`` works on a vector env as
``info["vehicles"]["id"]`` does on a single one.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping

import numpy as np

from .state import SimvisState

#: The keys of :class:`VehicleTable`, documented in docs/envs.md.
VEHICLE_KEYS = (
    "id", "class", "visibility", "hidden", "listed", "obs_row", "x", "y", "heading", "vx", "vy", "speed",
    "lane_index", "lane", "length", "width", "height", "distance",
    "perceived_x", "perceived_y", "perceived_vx", "perceived_vy", "perceived_heading", "perceived_speed",
    "perceived_visibility",
)


class VehicleTable(Mapping):
    """One row per scene object within ``perception_range``; true states beside the perceived ones.

    Keys (all arrays of one length, ``lane_index`` a list): ``id``, ``class``, ``visibility`` (true),
    ``hidden`` / ``listed`` (by perception), ``obs_row`` (row in the observation, -1 if none), the true pose
    and motion in the ego frame (``x``, ``y``, ``heading``, ``vx``, ``vy``, ``speed``), ``lane_index``,
    ``lane``, ``length``, ``width``, ``height``, ``distance`` (centre, ground plane), and what perception
    reports: ``perceived_x``, ``perceived_y``, ``perceived_vx``, ``perceived_vy``, ``perceived_heading``,
    ``perceived_speed``, ``perceived_visibility`` (NaN where not listed).
    """

    __slots__ = ("_data",)

    def __init__(self, data: dict) -> None:
        self._data = dict(data)

    def __getitem__(self, key: str):
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __eq__(self, other: object) -> bool:
        """Equal when both have the same keys and equal columns (NaN equal to NaN): determinism checks."""
        if not isinstance(other, VehicleTable):
            return NotImplemented
        if list(self._data) != list(other._data):
            return False
        for k, a in self._data.items():
            b = other._data[k]
            if isinstance(a, list):
                if a != b:
                    return False
            elif not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
                return False
        return True

    __hash__ = None  # mutable arrays inside

    def __repr__(self) -> str:
        return f"VehicleTable({len(self._data['id'])} vehicles, keys={list(self._data)})"

    @classmethod
    def from_state(cls, env, st: SimvisState, obs_rows: Mapping) -> VehicleTable:
        """The table of a simvis env's current state; ``obs_rows`` maps simvis id -> observation row."""
        rows = np.flatnonzero(st.in_range)
        objs = [st.objects[i] for i in rows]
        boxes = st.scene.boxes[rows]
        vel = np.array([o.velocity for o in objs], dtype=np.float64).reshape(-1, 2)
        c, s = np.cos(env.vehicle.heading), np.sin(env.vehicle.heading)
        listed = st.listed[rows]
        ids = st.scene.ids[rows]
        pb = st.perceived_boxes[rows]
        pv = st.perceived_velocity[rows]

        def perceived(values: np.ndarray) -> np.ndarray:
            return np.where(listed, values, np.nan)

        return cls(
            {
                "id": ids,
                "class": st.scene.classes[rows].astype(object),  # object dtype: gymnasium's checker compares it
                "visibility": st.visibility[rows],
                "hidden": ~listed,
                "listed": listed.copy(),
                "obs_row": np.array([obs_rows.get(int(i), -1) for i in ids], dtype=np.int64),
                "x": boxes[:, 0],
                "y": boxes[:, 1],
                "heading": boxes[:, 6],
                "vx": c * vel[:, 0] + s * vel[:, 1],
                "vy": -(-s * vel[:, 0] + c * vel[:, 1]),
                "speed": np.array([float(getattr(o, "speed", 0.0)) for o in objs]),
                "lane_index": [o.lane_index for o in objs],
                "lane": np.array([o.lane_index[2] if o.lane_index else -1 for o in objs], dtype=np.int64),
                "length": boxes[:, 3],
                "width": boxes[:, 4],
                "height": boxes[:, 5],
                "distance": np.hypot(boxes[:, 0], boxes[:, 1]),
                "perceived_x": perceived(pb[:, 0]),
                "perceived_y": perceived(pb[:, 1]),
                "perceived_vx": perceived(pv[:, 0]),
                "perceived_vy": perceived(pv[:, 1]),
                "perceived_heading": perceived(pb[:, 6]),
                "perceived_speed": perceived(np.hypot(pv[:, 0], pv[:, 1])),
                "perceived_visibility": perceived(st.perceived[rows]),
            }
        )

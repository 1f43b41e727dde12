"""Rule 7 of the rule planners: dropping lanes (an acceleration lane ends while its road goes on).

:class:`LaneDropRule` reads a lane drop from the map (the next road has no lane of that index), treats the
stationary objects at a dropping lane's end as that end (neither IDM leaders nor conflicts), caps the target
speed so the ego stops ``s0`` before it, and chooses the gap to merge into on the lanes beside it
(:meth:`LaneDropRule._merge_acceleration`, :meth:`LaneDropRule._gap_ahead_reachable`). Module docstring of
:mod:`agents.rule_based`, rule 7, has the full statement.
"""

from __future__ import annotations

import numpy as np

from .idm import IDMLongitudinal, idm_acceleration
from .observation import Perceived

__all__ = ["LaneDropRule"]


class LaneDropRule(IDMLongitudinal):
    """IDM longitudinal control plus rule 7 (dropping lanes): overrides the lane-drop hooks of the base."""

    @staticmethod
    def lane_drop(unwrapped, lane_index) -> bool:
        """Whether ``lane_index`` ends while its road goes on with fewer lanes (an acceleration lane): the map says
        so (the next road has no lane of that index); a road that simply ends is no lane drop."""
        _from, _to, _id = lane_index
        nxt = unwrapped.road.network.graph.get(_to, {})
        return bool(nxt) and all(int(_id) >= len(lanes) for lanes in nxt.values())

    def _lane_end_rows(self, lane, perceived: Perceived, s: np.ndarray, inside: np.ndarray) -> np.ndarray:
        """Which listed objects are the end of the dropping ``lane`` (stationary, centre within ``lane_end_zone``
        of its end; ``s``, ``inside``: their coordinates on it, :meth:`_in_lane`)."""
        if len(perceived) == 0:
            return np.zeros(0, bool)
        return inside & (perceived.speed < self.p.stationary_speed) & (s >= lane.length - self.p.lane_end_zone)

    def _lane_end_mask(self, unwrapped, ego, perceived: Perceived) -> np.ndarray:
        """Which listed objects are the end of a dropping lane on the ego's way (rule 7)."""
        mask = np.zeros(len(perceived), bool)
        for li, lane, _ in self._lanes_ahead_idx(unwrapped, ego, self.driving_lane(ego), depth=3):
            if self.lane_drop(unwrapped, li):
                s, inside = self._in_lane(lane, perceived.xy)
                mask |= self._lane_end_rows(lane, perceived, s, inside)
        return mask

    def _lane_end_gap(self, unwrapped, ego, perceived: Perceived, lane_index) -> float | None:
        """Bumper gap [m] from the ego to the end of ``lane_index`` if it is a dropping lane (the lane's end, or the
        rear of a lane-end object if nearer), else None."""
        if not self.lane_drop(unwrapped, lane_index):
            return None
        lane = unwrapped.road.network.get_lane(lane_index)
        end = float(lane.length)
        s, inside = self._in_lane(lane, perceived.xy)
        for i in np.flatnonzero(self._lane_end_rows(lane, perceived, s, inside)):
            end = min(end, float(s[i] - 0.5 * perceived.length[i]))
        return end - float(lane.local_coordinates(ego.position)[0]) - 0.5 * ego.LENGTH

    def lane_end_cap(self, unwrapped, ego, perceived: Perceived) -> float:
        """Rule 7's stop: on a dropping lane, the highest target speed from which braking at ``lane_end_decel``
        stops the ego ``s0`` before the lane's end, ``sqrt(2 lane_end_decel (gap - s0))`` (``inf`` elsewhere)."""
        end = self._lane_end_gap(unwrapped, ego, perceived, self.driving_lane(ego))
        if end is None:
            return np.inf
        return float(np.sqrt(2.0 * self.p.lane_end_decel * max(end - self.p.s0, 0.0)))

    def _drop_ahead(self, unwrapped, ego):
        """The dropping lane the ego drives on or is heading into (the ramp before an acceleration lane), or None."""
        for li, _, _ in self._lanes_ahead_idx(unwrapped, ego, self.driving_lane(ego), depth=3):
            if self.lane_drop(unwrapped, li):
                return li
        return None

    def _merge_acceleration(self, unwrapped, ego, perceived: Perceived, v: float, v0: float, drop) -> float:
        """Rule 7's gap selection on (or on the way into) the dropping lane ``drop``: the best, over the lanes beside
        it that go on, of IDM to that lane's leader (the ego matches the main road's speed and keeps a gap it can
        merge into); while that lane's follower is faster than the ego and too close for MOBIL's safety check, that
        follower is the leader at the jam gap (the ego lets it pass and falls in behind it instead of racing it to
        the lane's end). During the lane change: the target lane only."""
        if ego.target_lane_index != ego.lane_index and tuple(ego.target_lane_index[:2]) == tuple(ego.lane_index[:2]):
            targets = [ego.target_lane_index]
        else:
            _from, _to, _id = drop
            targets = [(_from, _to, k) for k in (_id - 1, _id + 1)
                       if 0 <= k < len(unwrapped.road.network.graph[_from][_to])
                       and not self.lane_drop(unwrapped, (_from, _to, k))]
        best = None
        end = self._lane_end_gap(unwrapped, ego, perceived, drop)
        changing = len(targets) == 1 and targets[0] == ego.target_lane_index
        b_safe = self.p.b_safe_mandatory
        for li in targets:
            lead, lead_gap, foll, foll_gap = self._neighbours(unwrapped, ego, perceived, li)
            # Not yet changing: the gap it will have by the time the ego is in that lane, not the gap beside it.
            a = self._leader_acceleration(perceived, v, v0, lead, lead_gap,
                                          opening_time=0.0 if changing else self.p.lane_change_time)
            if foll is not None and float(perceived.speed[foll]) > v:
                vf = float(perceived.speed[foll])
                if (idm_acceleration(vf, v0, foll_gap, v, self.p) < -b_safe
                        and not self._gap_ahead_reachable(perceived, v, v0, lead, lead_gap, vf, foll_gap, end)):
                    a = min(a, idm_acceleration(v, v0, self.p.s0, vf, self.p))
            best = a if best is None else max(best, a)
        return idm_acceleration(v, v0, np.inf, None, self.p) if best is None else best

    def _gap_ahead_reachable(self, perceived: Perceived, v: float, v0: float, lead, lead_gap: float, vf: float,
                             foll_gap: float, end: float | None) -> bool:
        """Rule 7's gap choice: whether the ego, accelerating by IDM (free road, or to the target lane's leader
        ``lead`` at constant speed), gets far enough ahead of the faster follower (speed ``vf``, bumper gap
        ``foll_gap``, constant speed) for MOBIL's safety check (its IDM braking at most ``b_safe``) while
        ``lane_change_time`` seconds of driving still fit before the dropping lane's end (``end``: bumper gap to
        it, None if unknown). If so the ego speeds up into the gap ahead of the follower; if not it lets the
        follower pass and falls in behind it. (Letting every faster follower pass from a low speed never ends: the
        ego entered at 15 m/s, 30 m/s traffic kept coming, and the ego stopped at the lane's end.)"""
        p = self.p
        dt = 0.25
        vl = None if lead is None else float(perceived.speed[lead])
        gap_f, gap_l, x = float(foll_gap), float(lead_gap), 0.0
        for _ in range(int(p.merge_lookahead / dt)):
            a = idm_acceleration(v, v0, np.inf, None, p)
            if vl is not None:
                a = min(a, idm_acceleration(v, v0, gap_l, vl, p))
            v_new = max(v + a * dt, 0.0)
            step = 0.5 * (v + v_new) * dt
            x += step
            gap_f += step - vf * dt
            if vl is not None:
                gap_l += vl * dt - step
            v = v_new
            if gap_f <= 0.0 or (end is not None and x + v * p.lane_change_time > end - p.s0):
                return False
            if idm_acceleration(vf, v0, gap_f, v, p) >= -p.b_safe_mandatory:
                return True
        return False

"""Rule 5 of the rule planners: MOBIL lane choice on what the observation lists.

:class:`MobilLaneChoice` finds the reachable side lanes, MOBIL's safety terms for moving into one (the ego's IDM
acceleration behind its new leader, its new follower's behind the ego), the public safety test
(:meth:`MobilLaneChoice.lane_change_safe`, also used by :mod:`agents.lane_change_guard`) and the choice itself
(:meth:`MobilLaneChoice._mobil`: the best incentive over the threshold, politeness 0; the mandatory limit out of a
dropping lane). :meth:`MobilLaneChoice.lane_change_allowed` is the hook the visibility rules refuse a change by.
"""

from __future__ import annotations

import numpy as np

from .idm import IDMLongitudinal, idm_acceleration
from .observation import Perceived

__all__ = ["MobilLaneChoice"]


class MobilLaneChoice(IDMLongitudinal):
    """IDM longitudinal control plus MOBIL's lane choice (rule 5)."""

    def _side_lanes(self, unwrapped, ego) -> dict:
        net = unwrapped.road.network
        _from, _to, _id = ego.lane_index
        out = {}
        for name, new_id in (("LANE_LEFT", _id - 1), ("LANE_RIGHT", _id + 1)):
            li = (_from, _to, new_id)
            try:
                lane = net.get_lane(li)
            except (KeyError, IndexError):
                continue
            if new_id < 0 or not lane.is_reachable_from(ego.position):
                continue
            out[name] = li
        return out

    def _lane_change_terms(self, unwrapped, ego, perceived: Perceived, li, v: float,
                           v0: float) -> tuple[float, float] | None:
        """MOBIL's safety terms for moving into lane ``li`` now: the ego's IDM acceleration behind its new leader
        and its new follower's behind the ego (``inf`` without one); None when either bumper gap is under 1 m."""
        lead, lead_gap, foll, foll_gap = self._neighbours(unwrapped, ego, perceived, li)
        if lead_gap <= 1.0 or foll_gap <= 1.0:
            return None
        if lead is None:
            a_new = idm_acceleration(v, v0, np.inf, None, self.p)
        else:
            g, vl, tg, s0 = self.leader_terms(perceived, lead, lead_gap)
            a_new = idm_acceleration(v, v0, g, vl, self.p, tg, s0)
        a_f = np.inf if foll is None else idm_acceleration(float(perceived.speed[foll]), v0, foll_gap, v, self.p)
        return a_new, a_f

    def lane_change_safe(self, unwrapped, ego, perceived: Perceived, action: str) -> bool:
        """Whether the lane change ``action`` (``"LANE_LEFT"`` / ``"LANE_RIGHT"``) passes MOBIL's safety test on
        what ``perceived`` lists: both bumper gaps over 1 m, neither the ego behind its new leader nor its new follower
        behind it braking harder than ``b_safe``. A side lane that does not exist is safe (the env ignores the
        action). ``unwrapped``: the unwrapped env, ``ego``: its ego vehicle."""
        li = self._side_lanes(unwrapped, ego).get(action)
        if li is None:
            return True
        terms = self._lane_change_terms(unwrapped, ego, perceived, li, float(ego.speed),
                                        float(self.target_speeds(ego).max()))
        return terms is not None and min(terms) >= -self.p.b_safe

    def lane_change_allowed(self, unwrapped, ego, perceived: Perceived, lane_index) -> bool:
        """Whether the planner may change into ``lane_index`` given what ``perceived`` lists (IDM+MOBIL: always; the
        gap checks of MOBIL come first). ``unwrapped``: the unwrapped env, ``ego``: its ego vehicle."""
        return True

    def _mobil(self, unwrapped, ego, perceived: Perceived, v: float, v0: float, a_old: float) -> str | None:
        best, best_gain = None, self.p.a_threshold
        b_safe = self.p.b_safe
        if self.lane_drop(unwrapped, ego.lane_index):  # rule 7: for the incentive, the lane's end is a stopped leader
            a_old = min(a_old, self._lane_acceleration(unwrapped, ego, perceived, ego.lane_index, v, v0,
                                                       lane_end="always"))
            b_safe = self.p.b_safe_mandatory  # the lane has to be left: a mandatory lane change
        for name, li in self._side_lanes(unwrapped, ego).items():
            terms = self._lane_change_terms(unwrapped, ego, perceived, li, v, v0)
            if terms is None:
                continue
            a_new, a_f = terms
            if a_new < -b_safe or a_f < -b_safe:
                continue
            if self.lane_drop(unwrapped, li):  # into a dropping lane: its end counts too (incentive only)
                end = self._lane_end_gap(unwrapped, ego, perceived, li)
                a_new = min(a_new, idm_acceleration(v, v0, end, 0.0, self.p))
            gain = a_new - a_old
            if gain > best_gain and self.lane_change_allowed(unwrapped, ego, perceived, li):
                best, best_gain = name, gain
        return best

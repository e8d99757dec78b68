"""The judge: a pure function from one flight's outcome (``FlightOutcome``) to its verdict
and metrics, against the matrix's pass criteria (``docs/gps-faults.md``)."""

from __future__ import annotations

import math
from typing import Any

from .matrix import Cell, Criteria
from .outcome import FlightOutcome


def _pct(values: Any, q: float) -> float | None:
    import numpy as np

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q)) if v.size else None


def judge(
    o: FlightOutcome, cell: Cell, crit: Criteria, params: dict[str, float] | None = None
) -> dict[str, Any]:
    """Metrics and the pass/fail verdict of one flown mission (from ground truth and status
    texts): ``status`` ("pass" or "fail"), ``reasons``, ``metrics`` and how it ended."""
    import numpy as np

    policy = o.policy
    reasons: list[str] = []
    metrics: dict[str, Any] = {}
    texts = o.texts
    failsafes = sorted({txt for _, txt in texts if txt.startswith("Failsafe:")})
    truth = o.truth
    if truth and not failsafes:  # a failsafe whose text was lost on a link that was down
        for t_x, new in _offboard_exits(truth):
            during = (truth["t"] >= t_x - 2.0) & (truth["t"] <= t_x)
            if (truth["link_fault"][during] != "").any():
                failsafes.append(f"Failsafe (text lost on the link): Offboard -> {new}")
    verdict: dict[str, Any] = {
        "outcome": o.status,
        "stage": o.stage,
        "reason": o.reason,
        "failsafes": failsafes,
        "gps_transitions": [[round(t, 3), w] for t, w in o.gps_transitions],
        "policy": policy,
    }
    reasons += [f"harness error: {err}" for err in o.harness_errors]
    if not truth:
        reasons.append("no ground truth recorded")
        return {**verdict, "status": "fail", "reasons": reasons, "metrics": metrics}

    t = truth["t"]
    armed = truth["armed"] > 0.5
    fr = o.frame
    n, e, _ = fr.to_ned_many(truth["lat"], truth["lon"], truth["alt"])
    _, cross = fr.track_many(n, e)
    across = np.abs(cross)
    metrics["mission_s"] = float(t[-1])
    st = o.stage_times
    track = st.get("track")
    # -- the fault window, as the vehicle had it (truth log) -----------------------------------
    active = (truth["gps_fault"] != "") | (truth["link_fault"] != "")
    onset = clear = None
    if cell.fault != "none":
        if active.any():
            idx = np.nonzero(active)[0]
            onset, clear = float(t[idx[0]]), float(t[min(idx[-1] + 1, len(t) - 1)])
            metrics["fault_onset_s"] = onset
            metrics["fault_clear_s"] = clear
            metrics["fault_s"] = clear - onset
        elif o.status == "completed":
            reasons.append("harness error: the fault never took effect on the vehicle")
    # -- cross-track during the fault, after it, recovery -------------------------------------
    end_post = float(t[-1])
    if "hold" in st and math.isfinite(st["hold"][1]):
        end_post = st["hold"][1]
    elif armed.any():
        end_post = float(t[np.nonzero(armed)[0][-1]])
    if onset is not None and clear is not None:
        during = (t >= onset) & (t <= clear) & armed
        if during.any():
            metrics["xt_fault_max_m"] = float(across[during].max())
            metrics["xt_fault_p95_m"] = _pct(across[during], 95)
        post = (t > clear) & (t <= end_post) & armed
        if post.sum() >= 2:
            metrics["xt_after_max_m"] = float(across[post].max())
            over = np.nonzero(post & (across > crit.recover_m))[0]
            if over.size == 0:
                metrics["recover_s"] = 0.0
            elif over[-1] + 1 < len(t) and post[over[-1] + 1]:
                metrics["recover_s"] = float(t[over[-1] + 1] - clear)
            else:
                metrics["recover_s"] = None
                metrics["not_recovered"] = True
        bound = crit.bound_m(policy, cell.duration_s)
        metrics["bound_m"] = bound
        xt = metrics.get("xt_fault_max_m")
        if xt is not None and xt > bound:
            reasons.append(
                f"cross-track {xt:.2f} m during the fault > bound {bound:.2f} m "
                f"({policy}, {cell.duration_s:g} s)"
            )
    if track is not None:
        t1 = track[1] if math.isfinite(track[1]) else float(t[-1])
        in_track = (t >= track[0]) & (t <= t1)
        if in_track.any():
            metrics["xt_track_max_m"] = float(across[in_track].max())
        if cell.fault == "none" and in_track.any():
            metrics["bound_m"] = crit.baseline_cross_track_m
            if metrics["xt_track_max_m"] > crit.baseline_cross_track_m:
                reasons.append(
                    f"cross-track {metrics['xt_track_max_m']:.2f} m while tracking > "
                    f"{crit.baseline_cross_track_m:.2f} m (no fault)"
                )
    if o.final_error_m is not None:
        metrics["final_error_m"] = o.final_error_m
    n2, e2 = fr.a2_ne
    metrics["end_from_a2_m"] = float(math.hypot(n[-1] - n2, e[-1] - e2))
    # -- touchdowns ----------------------------------------------------------------------------
    h = -truth["d"]
    contacts = np.nonzero((h[:-1] > 0.05) & (h[1:] <= 0.05))[0] + 1
    speeds = [float(truth["vd"][max(0, i - 3) : i + 1].max()) for i in contacts]
    metrics["touchdown_m_s"] = max(speeds) if speeds else None
    if speeds and max(speeds) > crit.max_touchdown_m_s:
        reasons.append(f"touched down at {max(speeds):.2f} m/s > {crit.max_touchdown_m_s:g} m/s")
    # -- how it ended -------------------------------------------------------------------------
    landed = (not armed[-1]) and abs(truth["d"][-1]) < 0.1
    metrics["landed_disarmed"] = bool(landed)
    if not landed:
        reasons.append("not landed and disarmed at the end")
    allowed = {"completed"}
    if policy == "land":
        allowed.add("gps_land")
    if policy == "abort":
        allowed.add("gps_abort")
    explained = _explained_failsafe(texts, truth, params or {})
    verdict["failsafe_explained"] = explained
    if crit.allow_failsafe and explained:
        allowed.add("failsafe")
    verdict["allowed_outcomes"] = sorted(allowed)
    starved = _unexplained_offboard_loss(texts, truth)
    if starved and o.lockstep:
        # In lockstep time stands while the harness is busy: setpoints cannot go stale, so
        # this is a bug in the harness or the fake, a failure and never a reason to re-fly.
        metrics["setpoint_starvation"] = True
        metrics["starved_in_lockstep"] = True
        reasons.append(
            f"lockstep: offboard setpoints stopped reaching the vehicle with no link fault "
            f"(at {starved:.1f} s): impossible in lockstep, a harness bug"
        )
    elif starved:
        metrics["setpoint_starvation"] = True
        reasons.append(
            f"harness: offboard setpoints stopped reaching the vehicle with no link fault "
            f"(at {starved:.1f} s; achieved sim speed {o.achieved_speed:.1f}x): the "
            "harness could not keep up"
        )
    if o.status not in allowed:
        why = f" ({o.stage}: {o.reason})" if o.stage else ""
        reasons.append(f"outcome {o.status}{why} not allowed ({', '.join(sorted(allowed))})")
    if metrics["mission_s"] > crit.max_mission_s:
        reasons.append(f"mission took {metrics['mission_s']:.0f} s > {crit.max_mission_s:g} s")
    return {
        **verdict,
        "status": "fail" if reasons else "pass",
        "reasons": reasons,
        "metrics": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in metrics.items()},
    }


def _explained_failsafe(
    texts: list[tuple[float, str]], truth: dict[str, Any], params: dict[str, float]
) -> str | None:
    """A failsafe the fault explains: the position-loss one, taking the configured action
    (COM_POSCTL_NAVL), after the estimator declared the position invalid; or the offboard-loss
    one during (or just after) a link fault."""
    import numpy as np

    invalid_at = [t for t, txt in texts if txt.startswith("EKF: position invalid")]
    action = {0: "holding altitude", 1: "landing", 2: "descending"}.get(
        int(params.get("COM_POSCTL_NAVL", 1)), "?"
    )
    t_arr, link = truth["t"], truth["link_fault"]
    for t, txt in texts:
        if txt == f"Failsafe: no position estimate, {action}" and any(ti <= t for ti in invalid_at):
            return "position loss"
        if txt.startswith("Failsafe: offboard signal lost"):
            near = (t_arr >= t - 2.0) & (t_arr <= t)
            if np.any(link[near] != ""):
                return "link loss"
    # During a link outage the vehicle's failsafe text is lost with everything else; its
    # leaving offboard while the link is down is then the offboard-loss failsafe.
    for t, _ in _offboard_exits(truth):
        near = (t_arr >= t - 2.0) & (t_arr <= t)
        if np.any(link[near] != ""):
            return "link loss"
    return None


def _unexplained_offboard_loss(texts: list[tuple[float, str]], truth: dict[str, Any]) -> float:
    """Sim time of an offboard-loss failsafe with no link fault anywhere near it (the
    harness, not the vehicle, failed to keep the setpoints coming), or 0."""
    import numpy as np

    t_arr, link = truth["t"], truth["link_fault"]
    for t, txt in texts:
        if txt.startswith("Failsafe: offboard signal lost"):
            near = (t_arr >= t - 2.0) & (t_arr <= t + 0.5)
            if not np.any(link[near] != ""):
                return t
    return 0.0


def _offboard_exits(truth: dict[str, Any]) -> list[tuple[float, str]]:
    """(t, new mode) of every change away from Offboard in the truth log."""
    mode = truth["mode"]
    out = []
    for i in range(1, len(mode)):
        if mode[i - 1] == "Offboard" and mode[i] != "Offboard":
            out.append((float(truth["t"][i]), str(mode[i])))
    return out

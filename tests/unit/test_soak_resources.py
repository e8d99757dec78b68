"""The soak process's leak check (``campaign_report.resource_summary``) on synthetic samples:
warm-up ends after 10 % of the runs and after every worker's first result, however late that
comes; a count that still grows over the second half of the warmed-up samples is a leak (a
pool that grows once and stays is not)."""

from __future__ import annotations

import json

from sitl_harness.soak.campaign_report import resource_summary
from sitl_harness.soak.store import RESOURCES_NAME


def _samples(tmp_path, sockets: list[int], seen: list[int]) -> dict:
    rows = [{"runs": 0, "rss_kb": 70000, "threads": 9, "fds": 40, "sockets": 18, "workers": 2}]
    for k, (s, w) in enumerate(zip(sockets, seen, strict=True), start=1):
        rows.append({"runs": k, "rss_kb": 70000, "threads": 11, "fds": 22 + s, "sockets": s,
                     "workers_seen": w})  # fmt: skip
    (tmp_path / RESOURCES_NAME).write_text("".join(json.dumps(r) + "\n" for r in rows))
    return resource_summary(tmp_path, None)


def test_a_worker_connecting_late_is_warm_up_not_a_leak(tmp_path):
    # 20 runs; the second worker's first result is run 4, its connection opens then.
    sockets = [20, 20, 20, 22] + [22] * 16
    seen = [1, 1, 1, 2] + [2] * 16
    res = _samples(tmp_path, sockets, seen)
    assert res["ok"] and res["sockets"] == [22, 22]


def test_sockets_growing_after_warm_up_are_a_leak(tmp_path):
    sockets = [20, 20, 20, 22] + [22 + k // 4 for k in range(16)]
    seen = [1, 1, 1, 2] + [2] * 16
    res = _samples(tmp_path, sockets, seen)
    assert not res["ok"] and res["sockets"] == [22, 25]


def test_a_pool_that_grows_once_after_warm_up_and_stays_is_not_a_leak(tmp_path):
    # Seen in a 20-run CI soak on the embedded cluster: two more sockets at run 5, then
    # nothing changed for 15 runs.
    sockets = [20, 20, 20, 20, 22] + [22] * 15
    seen = [1, 2] + [2] * 18
    res = _samples(tmp_path, sockets, seen)
    assert res["ok"] and res["sockets"] == [20, 22] and res["settled"]["sockets"] == 22


def test_a_count_growing_only_at_the_end_is_a_leak(tmp_path):
    sockets = [20] * 19 + [21]
    seen = [1, 2] + [2] * 18
    res = _samples(tmp_path, sockets, seen)
    assert not res["ok"] and res["sockets"] == [20, 21]


def test_without_worker_counts_the_old_rule_holds(tmp_path):
    """Samples of an older soak (no ``workers_seen``): 10 % and the worker count."""
    sockets = [20, 22] + [22] * 18
    res = _samples(tmp_path, sockets, [0] * 20)
    assert res["ok"] and res["sockets"] == [22, 22]

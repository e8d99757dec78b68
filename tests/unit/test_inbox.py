"""The inbox between MAVSDK's callback thread and the event loop: order kept, and while a
lockstep grant is out only the marker wakes the loop, with nothing left behind."""

from __future__ import annotations

import asyncio
import sys
import threading

from sitl_harness.inbox import Inbox


def _counting_inbox(loop: asyncio.AbstractEventLoop) -> tuple[Inbox, list[int], list[int]]:
    batches: list[int] = []
    deferred: list[int] = []
    inbox = Inbox(loop, lambda: batches.append(1), on_deferred=lambda: deferred.append(1))
    return inbox, batches, deferred


def test_items_are_applied_in_order_one_wake_per_batch():
    async def main() -> None:
        loop = asyncio.get_running_loop()
        inbox, batches, _ = _counting_inbox(loop)
        got: list[int] = []
        post = inbox.subscriber(got.append)
        for i in range(5):
            post(i)  # from the loop's own thread: one wake-up for the five
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        assert got == [0, 1, 2, 3, 4]
        assert len(batches) == 1

    asyncio.run(main())


def test_while_deferring_only_the_marker_wakes_and_everything_before_it_is_applied_first():
    async def main() -> None:
        loop = asyncio.get_running_loop()
        inbox, batches, deferred = _counting_inbox(loop)
        got: list[object] = []

        def on_marker(m: object) -> None:
            got.append(m)

        tel = inbox.subscriber(got.append)
        marker = inbox.subscriber(on_marker, wakes=True)
        inbox.deferring = True  # a grant is out
        t = threading.Thread(target=lambda: [tel(i) for i in range(3)])
        t.start()
        t.join()
        for _ in range(5):
            await asyncio.sleep(0.01)
        assert got == [] and batches == [], "telemetry woke the loop during the grant"
        assert len(deferred) == 3  # ... but counted as the vehicle heard
        threading.Thread(target=lambda: marker("M")).start()
        for _ in range(50):
            if got:
                break
            await asyncio.sleep(0.01)
        assert got == [0, 1, 2, "M"]
        assert not inbox.deferring
        tel(9)  # after the marker, telemetry wakes the loop again
        await asyncio.sleep(0.01)
        assert got[-1] == 9

    asyncio.run(main())


def test_no_item_is_left_behind_when_posts_race_the_markers():
    """A thread posts telemetry and markers as fast as it can while the loop sets
    ``deferring`` again after every marker (as each grant does), ending with a marker: with
    nothing posted after it, every item is applied, in order (no wake-up lost)."""
    n = 20_000

    async def main() -> None:
        loop = asyncio.get_running_loop()
        inbox, _, _ = _counting_inbox(loop)
        got: list[int] = []

        def on_marker(i: int) -> None:
            assert not inbox.deferring  # the inbox ended it before applying the marker
            got.append(i)
            loop.call_soon(setattr, inbox, "deferring", True)  # the next grant goes out

        tel = inbox.subscriber(got.append)
        marker = inbox.subscriber(on_marker, wakes=True)

        def vehicle() -> None:
            for i in range(n):
                (marker if i % 7 == 0 or i == n - 1 else tel)(i)

        inbox.deferring = True
        t = threading.Thread(target=vehicle)
        switch = sys.getswitchinterval()
        sys.setswitchinterval(1e-6)  # the threads interleave between any two bytecodes
        try:
            t.start()
            while t.is_alive():
                await asyncio.sleep(0)
        finally:
            sys.setswitchinterval(switch)
        for _ in range(400):
            if len(got) == n:
                break
            await asyncio.sleep(0.005)
        assert got == list(range(n))

    asyncio.run(main())


def test_a_marker_that_holds_stops_the_drain_until_release():
    """With a grant ahead, what the vehicle sent after marker k (its next period) must not
    reach the cache while the tasks woken at k run: a marker whose apply returns True holds
    the rest, in order, until ``release``; the next holding marker stops it again."""

    async def main() -> None:
        loop = asyncio.get_running_loop()
        inbox, _, _ = _counting_inbox(loop)
        got: list[object] = []

        def on_marker(m: object) -> bool:
            got.append(m)
            return True

        tel = inbox.subscriber(got.append)
        marker = inbox.subscriber(on_marker, wakes=True)
        for item in (1, "M1", 2, 3, "M2", 4):
            (marker if isinstance(item, str) else tel)(item)
        for _ in range(5):
            await asyncio.sleep(0.01)
        assert got == [1, "M1"] and inbox.held
        tel(5)  # arrives while held: queued behind the rest
        await asyncio.sleep(0.01)
        assert got == [1, "M1"]
        inbox.release()
        assert got == [1, "M1", 2, 3, "M2"] and inbox.held
        inbox.release()
        assert got == [1, "M1", 2, 3, "M2", 4, 5] and not inbox.held

    asyncio.run(main())

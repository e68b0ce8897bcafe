"""recede and Python threads: the GIL is released while the Rust core works, and one
Tracker stepped from two threads at once either serializes correctly or refuses the second
call with `recede.Error`; never a crash or a corrupt move."""

import random
import sys
import threading
import time

import numpy as np
import pytest

import recede

TARGET_SECONDS = 0.8  # how long the threaded `track` call should take


def spin(stop):
    """Counts blocks of 1000 loop iterations until `stop()`. `sleep(0)` between blocks lets
    a waiting thread have the GIL at once (without it, the switch interval of 1 s below
    would keep the other thread waiting that long after its Rust call returns)."""
    blocks = 0
    while not stop():
        for _ in range(1000):
            pass
        blocks += 1
        time.sleep(0)
    return blocks


@pytest.fixture()
def slow_switching():
    # With a switch interval of 1 s the interpreter itself takes the GIL from a running
    # thread at most once a second: whatever runs beside a call into recede runs because
    # the call released the GIL.
    old = sys.getswitchinterval()
    sys.setswitchinterval(1.0)
    yield
    sys.setswitchinterval(old)


def main_thread_share(call):
    """Runs `call()` on a second thread while the main thread counts: the main thread's
    count during the call over what it counts alone in that time, and the call's duration.
    """
    until = time.perf_counter() + 0.2
    rate = spin(lambda: time.perf_counter() > until) / 0.2

    times = {}
    entered = threading.Event()
    done = [False]

    def work():
        times["start"] = time.perf_counter()
        entered.set()
        call()
        times["end"] = time.perf_counter()
        done[0] = True

    worker = threading.Thread(target=work)
    worker.start()
    entered.wait()
    blocks = spin(lambda: done[0])
    worker.join()
    busy = times["end"] - times["start"]
    return blocks / (rate * busy), busy


def test_the_measure_sees_a_held_gil(slow_switching):
    # The control: `sorted` of a list of floats runs in C holding the GIL throughout. The
    # main thread waits for the GIL for the whole call and counts next to nothing: so a
    # call that held the GIL could not pass the test below.
    rng = random.Random(1)
    data = [rng.random() for _ in range(600_000)]
    share, busy = main_thread_share(lambda: sorted(data))
    assert busy > 0.1, f"the sort took {busy:.3f} s: too short to tell"
    assert share < 0.05, f"{share:.1%}: the measure does not see a held GIL"


def test_track_releases_the_gil(planar, slow_switching):
    # The planar arm's closed-form model: no Python in the step, so the whole run is Rust.
    # Size the run to last about TARGET_SECONDS here.
    started = time.perf_counter()
    recede.track(planar, duration=0.5)
    per_second = (time.perf_counter() - started) / 0.5
    duration = min(max(TARGET_SECONDS / per_second, 0.5), 120.0)

    out = {}
    share, busy = main_thread_share(lambda: out.update(run=recede.track(planar, duration=duration)))
    assert busy > 0.25, f"the run took {busy:.3f} s: too short to tell"
    assert out["run"]["summary"]["completed"] is True
    steps = round(duration / 0.005)
    assert out["run"]["u"].shape == (steps, 2)
    # Holding the GIL for the call, `track` would leave the main thread nothing while it
    # runs (it returns and sets `done` before the main thread gets the GIL back): a few
    # blocks at most, as the control above shows. Released, the main thread counts at its
    # own rate the whole time, on the second core. A quarter of that leaves room for the
    # other processes of a loaded 2-core machine and is still far from nothing.
    assert share > 0.25, (
        f"the main thread counted {share:.1%} of its own rate during the {busy:.3f} s "
        "run: the GIL was not released"
    )


@pytest.mark.parametrize(
    "settings",
    [
        {"constraints": "none", "solver": "riccati", "horizon": 400},
        # With limits: a QP warm-started from the previous plan, state a refused call must
        # not touch.
        {"horizon": 50},
    ],
    ids=["riccati", "qp"],
)
def test_one_tracker_stepped_from_two_threads(planar, settings):
    # Long steps from two threads at the same measured state. Every
    # move that comes back must be one of the single-threaded run's, bit for bit; the moves
    # made are steps 0 … m-1, each once, in order within each thread; the calls that do not
    # make a move raise recede.Error (another thread is stepping) and leave k alone.
    ref = recede.Reference.sine(planar, duration=2.0)
    q, v = np.asarray(planar.home) + 0.01, np.zeros(2)
    attempts = 60

    single = recede.Tracker(planar, ref, **settings)
    started = time.perf_counter()
    want = [np.array(single.step(q, v)) for _ in range(2 * attempts + 1)]
    pause = (time.perf_counter() - started) / len(want)
    index = {u.tobytes(): k for k, u in enumerate(want)}
    assert len(index) == len(want), "the single-threaded moves are not all distinct"

    shared = recede.Tracker(planar, ref, **settings)
    barrier = threading.Barrier(2)
    moves = {0: [], 1: []}
    refused = {0: [], 1: []}
    other = []

    def work(i):
        barrier.wait()
        for _ in range(attempts):
            try:
                moves[i].append(np.array(shared.step(q, v)))
            except recede.Error as e:
                refused[i].append(str(e))
            except BaseException as e:  # noqa: BLE001 - anything else is the failure
                other.append(repr(e))
            # About one step between calls: each thread holds the tracker about half of the
            # time, so the moves interleave and calls still collide.
            time.sleep(pause)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()

    assert not other, other
    made = len(moves[0]) + len(moves[1])
    assert shared.k == made
    steps_of = {i: [index.get(u.tobytes()) for u in moves[i]] for i in moves}
    for i, ks in steps_of.items():
        assert None not in ks, f"thread {i} got a move that no step of a single thread makes"
        assert ks == sorted(ks), f"thread {i}: steps out of order {ks}"
    assert sorted(steps_of[0] + steps_of[1]) == list(range(made))
    for message in refused[0] + refused[1]:
        assert "thread" in message, message
    # Once both threads are done, the tracker goes on from step `made` as a single thread.
    assert np.array_equal(np.array(shared.step(q, v)), want[made])
    print(
        f"two threads: {len(moves[0])} + {len(moves[1])} moves, "
        f"{len(refused[0]) + len(refused[1])} calls refused"
        + (
            f" ({refused[0][0] if refused[0] else refused[1][0]})"
            if refused[0] or refused[1]
            else ""
        )
    )


def test_reads_wait_for_a_step_in_another_thread(planar):
    # k, steps and stats read while another thread steps: each read waits for the step in
    # progress and sees a consistent tracker (k between 0 and the steps done), none refused.
    ref = recede.Reference.sine(planar, duration=2.0)
    trk = recede.Tracker(planar, ref, constraints="none", solver="riccati", horizon=400)
    nodes = ref.sample(planar)
    done = threading.Event()

    def stepper():
        for k in range(200):
            trk.step(nodes["q"][k], nodes["v"][k])
        done.set()

    worker = threading.Thread(target=stepper)
    worker.start()
    reads, seen = 0, []
    while not done.is_set():
        seen.append(trk.k)
        assert trk.steps == 400
        trk.stats
        reads += 1
    worker.join()
    assert reads > 10
    assert seen == sorted(seen) and 0 <= seen[0] and seen[-1] <= 200
    assert trk.k == 200

"""The adaptive CPU thread choice (csrc/cpu/adaptive_threads.h), driven with injected step times.

Nothing here times real work: ``_record_injected_step`` feeds the same per-scene-class table
that real steps feed, so the decisions are deterministic. One test runs real steps to check the
seam between the steps and the table (classes and counts, not speed).
"""
from __future__ import annotations

import pytest
import torch

import torchmpm
from torchmpm.cpu_threads import _record_injected_step

pytestmark = pytest.mark.skipif(not torchmpm.available(), reason="needs the compiled extension")

KIND = ("forward", 3, "float32")
DECIDE_STEPS = 5  # one warm-up, then two steps in each mode


@pytest.fixture(autouse=True)
def fresh_choice():
    torchmpm.set_cpu_thread_policy("adaptive")  # also forgets what was measured
    yield
    torchmpm.set_cpu_thread_policy("adaptive")


def _steps(n: int, particles: int, threads: int, parallel_ns: float, serial_ns: float, kind=KIND) -> list:
    """Feed n steps; the modes they ran in (True = serial)."""
    return [_record_injected_step(*kind, particles, threads, parallel_ns, serial_ns) for _ in range(n)]


def _class(particles: int, threads: int, kind=KIND) -> dict:
    match = [r for r in torchmpm.cpu_thread_stats()
                if (r["pass"], r["dim"], r["dtype"]) == kind and r["threads"] == threads
                and r["particles"][0] <= particles <= r["particles"][1]]
    assert len(match) == 1, torchmpm.cpu_thread_stats()
    return match[0]


@pytest.mark.parametrize("parallel_ns,serial_ns,mode", [(5.4, 8.3, "parallel"), (8.3, 5.4, "serial")])
def test_decides_within_five_steps_alternating_after_a_warm_up(parallel_ns, serial_ns, mode):
    ran = _steps(DECIDE_STEPS, 64000, 2, parallel_ns, serial_ns)
    assert ran == [False, False, True, False, True]  # warm-up, then parallel / serial alternating
    row = _class(64000, 2)
    assert row["mode"] == mode and row["decided_after"] == DECIDE_STEPS
    assert row["parallel_steps"] == 2 and row["serial_steps"] == 2  # the warm-up is not counted
    assert row["parallel_ns_per_particle"] == pytest.approx(parallel_ns)
    assert row["serial_ns_per_particle"] == pytest.approx(serial_ns)
    after = _steps(10, 64000, 2, parallel_ns, serial_ns)
    assert after == [mode == "serial"] * 10  # no probe this soon


def test_a_slow_warm_up_does_not_decide():
    """The warm-up pays first-touch costs: a 100x slower first parallel step must not make serial win."""
    _record_injected_step(*KIND, 64000, 2, 540.0, 8.3)
    _steps(DECIDE_STEPS - 1, 64000, 2, 5.4, 8.3)
    assert _class(64000, 2)["mode"] == "parallel"


def test_undecided_class_reports_deciding():
    _steps(3, 64000, 2, 5.4, 8.3)
    row = _class(64000, 2)
    assert row["mode"] == "deciding" and row["decided_after"] is None


def test_two_scene_sizes_decide_separately():
    """1,000 and 64,000 particles of the same kind keep their own decisions, interleaved."""
    for _ in range(DECIDE_STEPS):
        _record_injected_step(*KIND, 1000, 2, 30.0, 10.0)   # small: serial faster
        _record_injected_step(*KIND, 64000, 2, 5.4, 8.3)    # large: parallel faster
    small, large = _class(1000, 2), _class(64000, 2)
    assert small["particles"] != large["particles"]
    assert small["mode"] == "serial" and large["mode"] == "parallel"
    assert small["decided_after"] == large["decided_after"] == DECIDE_STEPS


def test_other_step_kinds_decide_separately():
    backward = ("backward", 3, "float32")
    _steps(DECIDE_STEPS, 64000, 2, 5.4, 8.3)
    _steps(DECIDE_STEPS, 64000, 2, 9.0, 6.0, kind=backward)
    assert _class(64000, 2)["mode"] == "parallel"
    assert _class(64000, 2, kind=backward)["mode"] == "serial"


def test_a_thread_count_change_decides_again():
    _steps(DECIDE_STEPS, 64000, 4, 5.4, 8.3)
    assert _class(64000, 4)["mode"] == "parallel"
    # With 2 threads the same scene starts afresh: a warm-up, then both modes timed.
    ran = _steps(DECIDE_STEPS, 64000, 2, 9.0, 8.3)
    assert ran == [False, False, True, False, True]
    assert _class(64000, 2)["mode"] == "serial" and _class(64000, 2)["decided_after"] == DECIDE_STEPS
    assert _class(64000, 4)["mode"] == "parallel"  # the 4-thread decision is kept for its count


def test_a_mode_that_becomes_twice_as_slow_is_left():
    """Parallel chosen at 5.4 ns vs serial 8.3; other processes then make parallel 2x slower than serial."""
    _steps(DECIDE_STEPS, 64000, 2, 5.4, 8.3)
    ran = _steps(12, 64000, 2, 16.6, 8.3)
    row = _class(64000, 2)
    assert row["mode"] == "serial" and row["switches"] == 1
    assert ran.index(True) <= 3  # left within a few slow steps, well before the first planned probe (16)
    # And back when the cores are free again, at a later probe.
    _steps(200, 64000, 2, 5.4, 8.3)
    assert _class(64000, 2)["mode"] == "parallel"


def test_a_slightly_slower_other_mode_is_probed_rarely_and_not_taken():
    """Re-measurement backs off exponentially (16, 32, ... capped at 512 steps) while the choice holds."""
    _steps(DECIDE_STEPS, 64000, 2, 5.4, 5.8)
    ran = _steps(2000, 64000, 2, 5.4, 5.8)
    row = _class(64000, 2)
    assert row["mode"] == "parallel" and row["switches"] == 0
    # 16 + 32 + ... + 512 = 1008 steps for six probes, then one every 512: 7-8 probes in 2000 steps.
    assert 6 <= row["probes"] <= 8
    assert sum(ran) == 2 * row["probes"]  # each probe runs two serial steps
    assert ran[:16] == [False] * 16


def test_a_probe_that_is_faster_switches():
    _steps(DECIDE_STEPS, 64000, 2, 5.4, 8.3)
    _steps(40, 64000, 2, 5.4, 4.0)  # serial got faster (e.g. the other cores got busy)
    assert _class(64000, 2)["mode"] == "serial"


def _steps_with(parallel_seq: list, serial_ns: float, n: int, particles: int = 64000, threads: int = 2) -> list:
    """n steps whose parallel ones take the next time of parallel_seq (then its last) per particle."""
    ran, used = [], 0
    for _ in range(n):
        serial = _record_injected_step(*KIND, particles, threads, parallel_seq[min(used, len(parallel_seq) - 1)],
                                       serial_ns)
        used += 0 if serial else 1
        ran.append(serial)
    return ran


def test_one_lucky_or_unlucky_step_does_not_decide():
    """Each mode is judged by its fastest step while deciding: one preempted step (5x) does not count."""
    ran = _steps_with([5.4, 5.4, 27.0, 5.4], 8.3, DECIDE_STEPS)  # warm-up, P, S, P (preempted), S
    assert ran == [False, False, True, False, True]
    assert _class(64000, 2)["mode"] == "parallel"


def test_a_probe_with_one_lucky_step_does_not_switch():
    """Serial chosen (5.4 vs 8.3); a later parallel probe has one step at 4.0 and one at 8.3: kept serial."""
    ran = _steps_with([8.3, 8.3, 8.3, 4.0, 8.3], 5.4, DECIDE_STEPS + 40)
    row = _class(64000, 2)
    assert ran[DECIDE_STEPS:].count(False) >= 2  # the probe ran
    assert row["mode"] == "serial" and row["switches"] == 0


def test_injected_step_arguments_are_checked():
    with pytest.raises(ValueError, match="particles and threads"):
        _record_injected_step(*KIND, 0, 2, 1.0, 1.0)
    with pytest.raises(ValueError, match="step kind"):
        torch.ops.torchmpm._cpu_thread_record_injected(8, 1000, 2, 1.0, 1.0)


def test_real_steps_feed_their_scene_class():
    """Real 3D steps of two sizes, with 2 threads: one class each, the first step a warm-up."""
    from helpers import random_inputs, step_kwargs

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        torchmpm.set_cpu_thread_policy("adaptive")
        for n, steps in ((5000, 7), (20000, 3)):
            inp = random_inputs(3, B=1, N=n, dtype=torch.float32, lo=0.3, hi=0.6, actuation=False, seed=3)
            kw = step_kwargs(3, grid=32, dt=1e-4)
            state = tuple(inp[k] for k in ("x", "v", "C", "F"))
            params = {k: inp[k] for k in ("mass", "volume", "mu", "lam")}
            with torch.no_grad():
                for _ in range(steps):
                    state = torchmpm.mpm_step(*state, **params, **kw)
        small, large = _class(5000, 2), _class(20000, 2)
    finally:
        torch.set_num_threads(before)
        torchmpm.set_cpu_thread_policy("adaptive")
    assert small["parallel_steps"] + small["serial_steps"] == 6
    assert small["decided_after"] == DECIDE_STEPS and small["mode"] in ("parallel", "serial")
    assert large["parallel_steps"] + large["serial_steps"] == 2 and large["mode"] == "deciding"


def test_steps_of_two_models_in_turn_keep_separate_classes():
    """Neo-Hookean and sand steps of one scene size, in turn, with 2 threads: one class per model, each
    timing its own steps (a sand step costs 2-3 times a neo-Hookean one, so pooled times would compare
    one model's serial steps with the other's parallel ones)."""
    from helpers import random_inputs, step_kwargs

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        torchmpm.set_cpu_thread_policy("adaptive")
        inp = random_inputs(3, B=1, N=5000, dtype=torch.float32, lo=0.3, hi=0.6, actuation=False, seed=3)
        kw = step_kwargs(3, grid=32, dt=1e-4)
        kw.pop("material", None)
        state = tuple(inp[k] for k in ("x", "v", "C", "F"))
        params = {k: inp[k] for k in ("mass", "volume", "mu", "lam")}
        with torch.no_grad():
            for _ in range(4):
                for material in ("neo_hookean", "sand"):
                    extra = {"friction_angle": 30.0} if material == "sand" else {}
                    torchmpm.mpm_step(*state, **params, **kw, material=material, **extra)
        rows = [r for r in torchmpm.cpu_thread_stats() if (r["pass"], r["dim"], r["dtype"]) == KIND]
    finally:
        torch.set_num_threads(before)
        torchmpm.set_cpu_thread_policy("adaptive")
    by_model = {r["material"]: r for r in rows}
    assert sorted(by_model) == ["neo_hookean", "sand"], rows
    for r in by_model.values():
        assert r["parallel_steps"] + r["serial_steps"] == 3  # its own 4 steps, the first a warm-up
        assert not r["viscous"] and not r["fields"]

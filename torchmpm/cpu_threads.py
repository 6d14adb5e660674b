"""How the CPU step uses threads.

By default (``"adaptive"``) each CPU step measures itself: it runs its passes on
torch's intra-op threads (``torch.get_num_threads()``) while that is faster,
and on the calling thread while it is not, as when other processes keep the
cores busy and a multi-threaded step would wait for descheduled threads
(csrc/cpu/adaptive_threads.h). The choice is made per scene class (step kind,
dtype, a power-of-two size class of batch * particles, thread count) within its
first five steps: one warm-up step, then two in each mode, alternating. It
re-measures the other mode after 16 steps, the gap doubling up to 512 while the
choice holds, and at once when the chosen mode becomes 1.5x slower than the
other was. :func:`cpu_thread_stats` reports each class's decision.
A batch of at least ``torch.get_num_threads()`` elements runs its
parallel mode element by element: each element's whole step on one thread
(csrc/cpu/batch_parallel.h). Every mode gives bitwise the same results; only
the speed differs.
``torch.set_num_threads(1)`` still makes every step single-threaded.
"""
from __future__ import annotations

from typing import Dict, List

import torch

from .materials import MATERIALS
from .ops import extension

POLICIES = ("adaptive", "parallel", "serial")
# The step kinds in csrc/cpu/adaptive_threads.h's order: step_kind(backward, dim, double).
_KINDS = [(p, d, t) for p in ("forward", "backward") for d in (2, 3) for t in ("float32", "float64")]
# thread_choice_stats()'s numbers per scene class, in its order.
_FIELDS = ("kind", "size_class", "threads", "serial", "decided_after", "parallel_steps", "serial_steps", "probes",
           "switches", "parallel_ns_per_particle", "serial_ns_per_particle", "by_element_steps", "model")
_COUNTS = ("size_class", "threads", "decided_after", "parallel_steps", "serial_steps", "probes", "switches",
           "by_element_steps")


def set_cpu_thread_policy(policy: str) -> None:
    """Choose how CPU steps use threads; resets what the adaptive choice measured.

    Args:
        policy: ``"adaptive"`` (default): measure and use the faster of torch's
            threads and the calling thread; ``"parallel"``: always torch's
            threads; ``"serial"``: always the calling thread.
    """
    if policy not in POLICIES:
        raise ValueError(f"set_cpu_thread_policy: policy must be one of {POLICIES}, got {policy!r}")
    extension.require("torchmpm.set_cpu_thread_policy")
    torch.ops.torchmpm.set_cpu_thread_policy(policy)


def cpu_thread_policy() -> str:
    """The current policy: ``"adaptive"``, ``"parallel"`` or ``"serial"``."""
    extension.require("torchmpm.cpu_thread_policy")
    return torch.ops.torchmpm.cpu_thread_policy()


def cpu_thread_stats() -> List[Dict[str, object]]:
    """What the adaptive choice measured and decided, one dict per scene class that ran.

    A scene class is a step kind (``pass`` "forward"/"backward", ``dim``,
    ``dtype``), a size class (``particles``: the range ``(lo, hi)`` of
    batch * particles per element, a power of two wide; ``size_class`` its
    floor(log2)) and ``threads`` (``torch.get_num_threads()`` when it ran).
    Each dict also has ``mode`` ("parallel" or "serial": the mode it uses now,
    "deciding" before its first decision) and ``serial`` (the same as a bool),
    ``decided_after`` (steps of the class until its first decision, the warm-up
    step included; None while deciding), ``parallel_steps`` / ``serial_steps``
    (timed steps in each mode, the warm-up not counted), ``probes``
    (re-measurements of the other mode), ``switches``,
    ``parallel_ns_per_particle`` / ``serial_ns_per_particle`` (median of the
    latest steps in each mode, NaN if none), and ``by_element_steps`` (steps
    that ran element by element, timed or not). A class is also kept per model:
    ``material`` (the step's model name, or ``"per-particle"`` for a mixed scene),
    ``viscous`` and ``fields`` (bools), since models differ in cost. Forced
    policies time nothing, so under them only classes with element-by-element
    steps appear.
    """
    extension.require("torchmpm.cpu_thread_stats")
    flat = torch.ops.torchmpm.cpu_thread_stats()
    n = len(_FIELDS)
    out = []
    for i in range(0, len(flat), n):
        row = dict(zip(_FIELDS, flat[i:i + n]))
        pass_, dim, dtype = _KINDS[int(row.pop("kind"))]
        for k in _COUNTS:
            row[k] = int(row[k])
        deciding = row["decided_after"] < 0
        row["decided_after"] = None if deciding else row["decided_after"]
        row["serial"] = bool(row["serial"])
        code = int(row.pop("model"))  # scene_model(): material * 4 + 2 viscous + fields
        material = code // 4
        row["material"] = MATERIALS[material] if 0 <= material < len(MATERIALS) else "per-particle"
        row["viscous"], row["fields"] = bool(code & 2), bool(code & 1)
        c = row["size_class"]
        mode = "deciding" if deciding else ("serial" if row["serial"] else "parallel")
        out.append({"pass": pass_, "dim": dim, "dtype": dtype, "particles": (2 ** c, 2 ** (c + 1) - 1),
                    "mode": mode, **row})
    return out


def _record_injected_step(pass_: str, dim: int, dtype: str, particles: int, threads: int, parallel_ns: float,
                          serial_ns: float) -> bool:
    """Test hook: feed the adaptive choice one step that took ``parallel_ns`` or ``serial_ns``
    per particle (whichever mode it picks for that scene class), running nothing.

    Args:
        pass_, dim, dtype: the step kind, as in :func:`cpu_thread_stats`.
        particles: batch * particles per element of the step.
        threads: the thread count the step ran with.
        parallel_ns, serial_ns: ns per particle of the step in each mode.

    Returns:
        Whether the choice ran this step on the calling thread.
    """
    extension.require("torchmpm._cpu_thread_record_injected")
    kind = _KINDS.index((pass_, dim, dtype))
    return torch.ops.torchmpm._cpu_thread_record_injected(kind, particles, threads, parallel_ns, serial_ns)

"""What every example shares: arguments, output folder, the training loop, video and loss curve.

An example builds its scene, then::

    args = parser(__doc__, iters=100, steps=1024).parse_args()
    run = Run(args, "walker2d")              # seeds, threads, device, output folder
    for it in run.iterations():               # progress bar, s/iteration
        loss = ...; loss.backward(); opt.step()
        run.log(it, loss)                     # records the loss curve
    frames = frames_2d(xs, ...)               # or frames_3d
    run.finish(final_loss, frames, metrics)   # video, loss curve, summary; prints "final loss: V" last

Outputs in ``--out``: ``video.mp4`` (``--video gif`` for a GIF), ``loss_curve.png``,
``still.png`` (a few frames side by side) and ``result.json`` (the measured numbers).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from typing import Dict, Iterator, List, Optional, Sequence

import numpy as np
import torch

from torchmpm.progress import ProgressBar
from torchmpm.viz import Camera, plot_loss_curve, render_frame_2d, render_frame_3d, save_video

__all__ = ["parser", "Run", "frames_2d", "frames_3d", "pick_steps", "train_forward", "final_rollout"]


def parser(doc: Optional[str], *, iters: int, steps: int, lr: Optional[float] = None) -> argparse.ArgumentParser:
    """The common command line: ``--iters --steps --device --out --seed --threads --video --frames``."""
    first = (doc or "").strip().split("\n\n")[0]
    p = argparse.ArgumentParser(description=first, epilog=(doc or "").strip()[len(first):].strip() or None,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--iters", type=int, default=iters, help=f"optimisation iterations (default {iters})")
    p.add_argument("--steps", type=int, default=steps, help=f"simulation steps per rollout (default {steps})")
    if lr is not None:
        p.add_argument("--lr", type=float, default=lr, help=f"learning rate (default {lr})")
    p.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    p.add_argument("--out", default=None, help="output folder (default out/<example>)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: these scenes are small, and on a shared machine idle-waiting "
                        "OpenMP threads cost more than they gain; 0 = torch's choice)")
    p.add_argument("--video", choices=("mp4", "gif"), default="mp4", help="video format (default mp4)")
    p.add_argument("--frames", type=int, default=120, help="frames in the video of the final rollout (default 120)")
    return p


class Run:
    """Seeds, threads, device and output folder of one example run; collects losses and timings."""

    def __init__(self, args: argparse.Namespace, name: str) -> None:
        self.args = args
        self.name = name
        if args.iters < 0 or args.steps < 1:
            sys.exit(f"{name}: --iters must be >= 0 and --steps >= 1")
        torch.manual_seed(args.seed)
        np.random.seed(args.seed)
        if args.threads:
            torch.set_num_threads(args.threads)
        self.device = torch.device(args.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            sys.exit(f"{name}: --device {args.device} asked for but CUDA is not available")
        self.out = args.out or os.path.join("out", name)
        os.makedirs(self.out, exist_ok=True)
        self.losses: List[float] = []
        self.wall: List[float] = []
        self.cpu: List[float] = []
        self.metrics: Dict[str, object] = {}
        self._bar: Optional[ProgressBar] = None
        self._t0 = time.perf_counter()

    # ------------------------------------------------------------------ training loop

    def iterations(self, iters: Optional[int] = None, desc: str = "train") -> Iterator[int]:
        """``range(iters)`` with a progress bar (on a terminal) and per-iteration wall/CPU timing."""
        n = self.args.iters if iters is None else iters
        self._bar = ProgressBar(n, f"{self.name} {desc}")
        try:
            for it in range(n):
                w, c = time.perf_counter(), time.process_time()
                yield it
                self.wall.append(time.perf_counter() - w)
                self.cpu.append(time.process_time() - c)
                post = {"loss": self.losses[-1]} if self.losses else {}
                self._bar.update(**post, s_it=self.wall[-1])
        finally:
            self._bar.close()
            self._bar = None

    def log(self, it: int, loss, every: Optional[int] = None, **extra) -> None:
        """Record the loss of iteration ``it``; print a line every ``every`` iterations (default: ~10 lines)."""
        value = float(loss.detach() if isinstance(loss, torch.Tensor) else loss)
        self.losses.append(value)
        n = max(self.args.iters, 1)
        every = every or max(1, n // 10)
        if it % every == 0 or it == n - 1:
            more = "".join(f"  {k} {v:.5g}" if isinstance(v, float) else f"  {k} {v}" for k, v in extra.items())
            self.print(f"iter {it:4d}  loss {value:.5f}{more}")

    def print(self, text: str) -> None:
        """Print a line without mangling the progress bar."""
        if self._bar is not None and self._bar.enabled:
            self._bar.stream.write("\r\033[K")
            self._bar.stream.flush()
        print(text, flush=True)

    def seconds_per_iteration(self) -> Dict[str, float]:
        """Wall and CPU seconds per iteration: mean and median (the first iteration included)."""
        if not self.wall:
            return {}
        return {"wall_mean": float(np.mean(self.wall)), "wall_median": float(np.median(self.wall)),
                "cpu_mean": float(np.mean(self.cpu)), "threads": torch.get_num_threads()}

    # ------------------------------------------------------------------ outputs

    def finish(self, final_loss: float, frames: Sequence[np.ndarray], metrics: Optional[Dict[str, object]] = None,
               fps: float = 30.0, still_image: Optional[np.ndarray] = None) -> None:
        """Write the video, still, loss curve and result.json; print the summary, then ``final loss: V``.

        ``still_image``: the picture for ``still.png`` (default: four frames of the video side by side).
        """
        metrics = dict(metrics or {})
        self.metrics.update(metrics)
        video = os.path.join(self.out, f"video.{self.args.video}")
        if frames:
            save_video(frames, video, fps=fps)
        if still_image is not None:
            import imageio.v3 as iio
            iio.imwrite(os.path.join(self.out, "still.png"), still_image, extension=".png")
        elif frames:
            still(frames, os.path.join(self.out, "still.png"))
        curve = os.path.join(self.out, "loss_curve.png")
        plot_loss_curve(self.losses + [final_loss] if self.losses else [final_loss], curve)
        spi = self.seconds_per_iteration()
        if spi:
            self.print(f"s/iteration: {spi['wall_mean']:.3f} wall (median {spi['wall_median']:.3f}), "
                       f"{spi['cpu_mean']:.3f} CPU, {spi['threads']} thread(s)")
        for k, v in metrics.items():
            self.print(f"{k}: {_fmt(v)}")
        total = time.perf_counter() - self._t0
        self.print(f"total time: {total:.1f} s; wrote {video}, {curve}")
        result = {"example": self.name, "args": vars(self.args), "final_loss": final_loss, "losses": self.losses,
                  "seconds_per_iteration": spi, "total_seconds": total, "metrics": metrics}
        with open(os.path.join(self.out, "result.json"), "w") as f:
            json.dump(result, f, indent=1, default=_jsonable)
        print(f"final loss: {final_loss:.6g}", flush=True)


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.5g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    return str(v)


def _jsonable(v: object):
    if isinstance(v, torch.Tensor):
        return v.tolist()
    if isinstance(v, (np.generic, np.ndarray)):
        return v.tolist()
    return str(v)


def pick_steps(steps: int, frames: int) -> List[int]:
    """About ``frames`` evenly spaced step indices in ``[0, steps)``, always including the last."""
    k = max(1, int(math.ceil(steps / max(frames, 1))))
    idx = list(range(0, steps, k))
    if idx[-1] != steps - 1:
        idx.append(steps - 1)
    return idx


def still(frames: Sequence[np.ndarray], path: str, n: int = 4) -> None:
    """``n`` frames of the video side by side (first to last), as a PNG."""
    import imageio.v3 as iio
    idx = np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int)
    gap = np.full((frames[0].shape[0], 4, 3), 255, np.uint8)
    row = [x for i in idx for x in (frames[i], gap)][:-1]
    iio.imwrite(path, np.concatenate(row, 1), extension=".png")


def frames_2d(xs: torch.Tensor, *, groups=None, activations: Optional[torch.Tensor] = None,
              domain=((0.0, 1.0), (0.0, 1.0)), floor: Optional[float] = None, resolution=(256, 256),
              markers: Optional[Sequence[tuple]] = None, radius: Optional[float] = None,
              colliders=None, materials=None) -> List[np.ndarray]:
    """Render recorded positions ``[T, N, 2]`` (one batch element) to frames.

    ``activations``: ``[T, N]`` per-particle activation for the colouring; ``markers``:
    ``(x, y, radius_px, rgb)`` discs drawn on top (goals, targets), static or a list per frame;
    ``colliders``: drawn under the particles, static or ``colliders(frame) -> list``;
    ``materials``: ``[N]`` material ids, passive particles coloured by material.
    """
    xs = xs.detach().cpu()
    acts = None if activations is None else activations.detach().cpu()
    out = []
    for t in range(xs.shape[0]):
        cs = colliders(t) if callable(colliders) else colliders
        img = render_frame_2d(xs[t], groups=groups, activation=None if acts is None else acts[t],
                              resolution=resolution, domain=domain, floor=floor, radius=radius, colliders=cs,
                              materials=materials)
        for m in markers or ():
            _disc(img, m, domain)
        out.append(img)
    return out


def _disc(img: np.ndarray, marker: tuple, domain) -> None:
    x, y, r, rgb = marker
    H, W = img.shape[:2]
    (x0, x1), (y0, y1) = domain
    cx, cy = (x - x0) / (x1 - x0) * W, (y1 - y) / (y1 - y0) * H
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d2 = (jj - cx) ** 2 + (ii - cy) ** 2
    ring = (d2 <= r * r) & (d2 >= (r - 2) ** 2)
    img[ring] = (np.asarray(rgb) * 255).astype(np.uint8)


def frames_3d(xs: torch.Tensor, *, groups=None, activations: Optional[torch.Tensor] = None,
              camera: Optional[Camera] = None, resolution=(240, 320), radius: float = 0.006,
              floor: Optional[float] = None, colliders=None, materials=None) -> List[np.ndarray]:
    """Render recorded positions ``[T, N, 3]`` to shaded frames (``render_frame_3d``).

    One floor and one camera for the whole video: ``floor`` (the scene's
    ``bound * dx``) defaults to under the lowest particle of any frame, the
    camera to :meth:`Camera.framing` of every frame. ``colliders`` and ``materials``
    as for :func:`frames_2d`.
    """
    xs = xs.detach().cpu()
    acts = None if activations is None else activations.detach().cpu()
    if floor is None:
        floor = float(xs[..., 1].min()) - radius
    if camera is None:
        camera = Camera.framing(xs, aspect=resolution[1] / resolution[0], floor=floor)
    return [render_frame_3d(xs[t], camera=camera, groups=groups, activation=None if acts is None else acts[t],
                            resolution=resolution, radius=radius, floor=floor,
                            colliders=colliders(t) if callable(colliders) else colliders, materials=materials)
            for t in range(xs.shape[0])]


def train_forward(run: "Run", sim, ctrl, opt, steps: int, loss_of, checkpoint_every: Optional[int] = None) -> None:
    """The locomotion loop: for each iteration roll out ``steps`` steps from rest,
    ``loss_of(final_state).backward()``, one optimiser step, log the loss."""
    for it in run.iterations():
        opt.zero_grad()
        loss = loss_of(sim.rollout(None, steps, ctrl, checkpoint_every=checkpoint_every).state)
        loss.backward()
        opt.step()
        run.log(it, loss)


def final_rollout(sim, ctrl, steps: int, frames: int):
    """The trained controller's rollout without gradients.

    Returns ``(result, xs [F, N, dim], activations [F, N])`` at ``frames`` evenly
    picked steps, for the video.
    """
    keep = set(pick_steps(steps, frames))
    xs = []
    with torch.no_grad():
        res = sim.rollout(None, steps, ctrl, record=("activation",),
                          callback=lambda t, s: xs.append(s.x[0].clone()) if t in keep else None)
    acts = sim.particle_activation(res.activations[sorted(keep), 0])
    return res, torch.stack(xs), acts


"""Rate control (beyond the thesis): the culling depth that meets a file size or a quality loss the user asks for.

The encoder's trade between size and quality is set by ΔMSE_MAX (thesis 6.3), a number no user can ask for. Rate
control turns "at most 2 MB" or "lose at most 0.3 dB" into a cut of one culling run (:class:`CullPath`):

1. the run starts as the encoder's own culling (the settings' ΔMSE_MAX over all the iterations) and, when a target
   lies deeper, goes on in stages at twice the ΔMSE_MAX each, until its end passes the target. It records the order
   in which splats were removed: each kept batch in the order design 1 chose it (cheapest first), so every prefix
   of the order — the scene after each pass, and every point between two — is a candidate, and the search spends
   no further scoring pass. A fresh run at a deeper ΔMSE_MAX would reach a given size in fewer, larger batches,
   which the culling approximation (Eq. 6.6) prices worse; starting from the default's path keeps its quality for
   targets near it;
2. a cheap *proxy* ranks the cuts: the bytes of the file with the AC coefficients zeroed where compaction will
   run, or the PSNR the cut scene loses on the evaluation views; bisection finds the cut at which the proxy meets
   the aim, the middle of the band the target accepts. For a size, the proxy is first calibrated by compacting
   the cut once (the ratio of compacted to zeroed bytes), since compaction keeps a scene-dependent share of AC;
3. the rest of the encoder (:func:`splatpress.encoder.compress_scene` with ``after_cull``: compensation,
   quantization, compaction, the final colour fit — "the tail") runs on that cut (for a loss, first on the end of
   the encoder's own culling: what the tail recovers varies along the path, and can even turn culling into a gain
   on an under-trained scene, so the first probe is the point a user knows), and what it reached corrects the
   proxy for the next cut (by the ratio of final to proxy size, or the difference of final to proxy loss; once
   two probes lie on either side of the target, by interpolating between them). At most ``MAX_PROBES`` tails run;
   the probe kept is the one closest to the target without passing it.

The file is never larger, and never loses more, than asked: when no probe meets the target, :class:`TargetMissed`
says what the probes reached, and nothing is written. Every culling iteration runs before compaction here (the
encoder's ``final_iterations`` are not split off), since the cut has to be chosen before the tail runs.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np
from tqdm import tqdm

from splatpress.cameras import Camera, View
from splatpress.codec import Encoded
from splatpress.codec.targets import PlyTarget, SpzTarget, Written
from splatpress.encoder import (
    EncodeReport,
    EncoderSettings,
    StepReport,
    compact_for,
    compress_scene,
    cull_summary,
    default_target,
    evaluation_psnr,
)
from splatpress.errors import SplatpressError
from splatpress.scene import GaussianScene
from splatpress.stages.cull import cull
from splatpress.stages.view_map import ViewMap

#: Past the encoder's own culling, the path deepens in at most this many stages, each at twice the ΔMSE_MAX of
#: the last (so down to 2⁵ times the settings'), each of ``STAGE_PASSES`` scoring passes.
DEEPEN_STAGES = 5
STAGE_PASSES = 4
#: Tails run at most: the first from the proxy alone, the next two corrected by what the last one reached.
MAX_PROBES = 3
#: A size target is reached when the file is at most the target and at least this fraction below it.
SIZE_TOLERANCE = 0.05
#: A loss target is reached when the loss is at most the target and at least this many dB below it.
LOSS_TOLERANCE = 0.05
GOALS = ("size", "loss")
_UNITS = {"": 1, "b": 1, "k": 10**3, "kb": 10**3, "m": 10**6, "mb": 10**6, "g": 10**9, "gb": 10**9,
          "kib": 2**10, "mib": 2**20, "gib": 2**30}


class TargetMissed(SplatpressError):
    """No probe met the target; the message says what they reached."""


def parse_size(text: str) -> int:
    """Bytes from ``"2000000"``, ``"2MB"``, ``"1.5 MiB"``, ``"800kB"`` (k, M, G decimal; KiB, MiB, GiB binary)."""
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([A-Za-z]*)\s*", text)
    unit = match.group(2).lower() if match else ""
    if not match or unit not in _UNITS:
        raise ValueError(f"not a size: {text!r} (give bytes, or a number with kB, MB, GB, KiB, MiB or GiB)")
    value = float(match.group(1)) * _UNITS[unit]
    if not 1 <= value < 2**63:
        raise ValueError(f"not a size: {text!r} (must be at least one byte)")
    return int(value)


@dataclass(frozen=True)
class Goal:
    """What the user asks for: ``size``, the file's bytes at most; ``loss``, the dB of evaluation PSNR lost at most
    (against the input scene on the report's evaluation views; below 0, a gain the colour fits must make)."""

    kind: str
    value: float

    def __post_init__(self) -> None:
        if self.kind not in GOALS:
            raise ValueError(f"a goal is one of {GOALS}, not {self.kind!r}")
        if not math.isfinite(self.value) or (self.kind == "size" and self.value < 1):
            raise ValueError(f"a {self.kind} target must be a finite number"
                             f"{' of at least one byte' if self.kind == 'size' else ' of dB'}, got {self.value!r}")

    @property
    def aim(self) -> float:
        """The middle of the band the target accepts: what the proxy is asked to meet."""
        if self.kind == "size":
            return self.value * (1.0 - SIZE_TOLERANCE / 2)
        return self.value - LOSS_TOLERANCE / 2

    def met(self, reached: float) -> bool:
        return reached <= self.value

    def close(self, reached: float) -> bool:
        """Met and within the tolerance below the target."""
        low = self.value * (1.0 - SIZE_TOLERANCE) if self.kind == "size" else self.value - LOSS_TOLERANCE
        return low <= reached <= self.value

    def show(self, x: float) -> str:
        return f"{x:,.0f} bytes" if self.kind == "size" else f"{x:.3f} dB"


@dataclass
class Probe:
    """One tail: the cut (splats removed, a prefix of the culling order), its proxy and what the file reached."""

    cut: int
    splats: int
    proxy: float
    reached: float  # the file's bytes, or the dB it lost
    bytes: int
    psnr: float
    seconds: float


def find_cut(proxy: Callable[[int], float], length: int, aim: float, decreasing: bool,
             progress: bool = True) -> int:
    """The cut r in 0…``length`` at which ``proxy`` (monotone in r: ``decreasing`` for size, increasing for loss)
    meets ``aim``: the least culling whose proxy is at most the aim (size), or the most culling whose proxy is at
    most the aim (loss); the end of the range nearest the aim when no cut meets it. Bisection: about log₂(length)
    proxy evaluations."""
    bar = tqdm(desc="rate control: find the cut", unit="eval", disable=not progress)

    def ok(r: int) -> bool:
        bar.update()
        return proxy(r) <= aim

    try:
        if decreasing:  # ok is False … False True … True: the first True
            if ok(0):
                return 0
            if not ok(length):
                return length
            lo, hi = 0, length  # ok(lo) False, ok(hi) True
        else:  # ok is True … True False … False: the last True
            if ok(length):
                return length
            if not ok(0):
                return 0
            lo, hi = 0, length  # ok(lo) True, ok(hi) False
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if ok(mid) == decreasing:
                hi = mid
            else:
                lo = mid
        return hi if decreasing else lo
    finally:
        bar.close()


class CullPath:
    """One culling run that goes as deep as a target needs, and every cut along it.

    It starts as the encoder's own culling (ΔMSE_MAX of the settings, all iterations, the budget spread over them),
    so that a target near the default's size is cut from the default's path; :meth:`deepen` continues it in stages
    of ``STAGE_PASSES`` passes, each at twice the last stage's ΔMSE_MAX, until a test on the scene at its end holds.
    ``order`` is the original indices of the removed splats, batch after batch, each batch cheapest first."""

    def __init__(self, scene: GaussianScene, references: Sequence[View], settings: EncoderSettings,
                 progress: bool = True, background: np.ndarray | None = None,
                 view_map: ViewMap | None = None) -> None:
        self.scene, self.references, self.settings, self.progress = scene, references, settings, progress
        self.background = background
        self.view_map = view_map
        self.parts: list[np.ndarray] = []
        self.order = np.zeros(0, np.int64)  # the parts, concatenated
        self.reports: list[dict] = []
        self.dmse_max = settings.dmse_max
        self.seconds = 0.0
        self._run(scene, settings.iterations, self.dmse_max, None)
        self.default_end = self.order.size  # where the encoder's own culling ends

    def keep(self, r: int) -> np.ndarray:
        keep = np.ones(self.scene.num_splats, bool)
        keep[self.order[:r]] = False
        return keep

    def cut(self, r: int) -> GaussianScene:
        """The scene without the first ``r`` splats of the order, in the original order."""
        return self.scene.subset(self.keep(r))

    def _run(self, start: GaussianScene, iterations: int, dmse_max: float,
             stop: Callable[[int], bool] | None) -> None:
        rows = np.flatnonzero(self.keep(self.order.size))  # original index of each splat of `start`

        def kept(_it: int, removed: np.ndarray) -> None:
            # recorded at once, so that ``stop`` sees the cut at the run's current end
            self.parts.append(rows[removed])
            self.order = np.concatenate([self.order, self.parts[-1]])

        t0 = time.perf_counter()
        _, log = cull(start, self.references, iterations=iterations, dmse_max=dmse_max,
                      objective=self.settings.objective, progress=self.progress, on_batch=kept,
                      stop=None if stop is None else lambda: stop(self.order.size), background=self.background,
                      view_map=self.view_map)
        self.seconds += time.perf_counter() - t0
        self.reports.append(cull_summary(log) | {"dmse_max": dmse_max})

    def deepen(self, reached: Callable[[int], bool]) -> bool:
        """Cull on past the end, stage by stage, until ``reached(cut)`` holds at the end; False if it does not
        when the path has run all its ``DEEPEN_STAGES`` stages (over every call)."""
        while len(self.reports) <= DEEPEN_STAGES:
            if reached(self.order.size):
                return True
            self.dmse_max *= 2.0
            self._run(self.cut(self.order.size), STAGE_PASSES, self.dmse_max, reached)
        return reached(self.order.size)


def compress_to_goal(scene: GaussianScene, references: Sequence[View], evaluation: Sequence[View],
                     position_cameras: Sequence[Camera] | None, goal: Goal,
                     settings: EncoderSettings | None = None, iteration: int | None = None,
                     references_kind: str = "", evaluation_kind: str = "", progress: bool = True,
                     carry_cameras: Sequence[Camera] | None = None,
                     target: SpzTarget | PlyTarget | None = None,
                     background: np.ndarray | None = None,
                     view_map: ViewMap | None = None) -> tuple[Encoded | Written, EncodeReport]:
    """The encoder (:func:`splatpress.encoder.compress_scene`, same arguments) at the cut of one culling run that
    meets ``goal``; raises :class:`TargetMissed` when none of the probes does. The report is the kept probe's, its
    first culling step the run cut there, and ``rate_control`` says what was asked, tried, chosen and reached."""
    settings = settings or EncoderSettings()
    if not settings.cull or settings.iterations < 1:
        raise ValueError("a size or loss target needs culling (at least one iteration)")
    if target is None:
        target = default_target(position_cameras, settings.codec, carry_cameras, iteration, background)
    start = time.perf_counter()
    base_psnr = evaluation_psnr(scene, evaluation, background)
    base_bytes = target.size(scene)
    compacts = settings.compact and target.compacts and scene.sh_degree > 0
    size_goal = goal.kind == "size"
    path = CullPath(scene, references, settings, progress, background, view_map)
    proxies: dict[int, float] = {}
    calibrations: list[dict] = []

    def proxy(r: int) -> float:
        """Bytes with the AC coefficients zeroed (where compaction runs), or the dB the cut loses."""
        if r not in proxies:
            cut = path.cut(r)
            if size_goal:
                if compacts:
                    cut.sh[:, 1:] = 0.0
                proxies[r] = float(target.size(cut))
            else:
                proxies[r] = base_psnr - evaluation_psnr(cut, evaluation, background)
        return proxies[r]

    def compacted_ratio(r: int) -> float:
        """Bytes of the cut after compaction and quantization over its proxy: how far the zeroed AC undershoots."""
        cut = target.quantize(path.cut(r), ("scale", "opacity", "rotation"))
        cut = compact_for(target, cut, [cam for cam, _ in references], settings, progress)
        ratio = target.size(target.quantize(cut, ("dc", "ac"))) / proxy(r)
        calibrations.append({"cut": r, "splats": scene.num_splats - r, "ratio": ratio})
        return ratio

    def meets(aim: float) -> Callable[[int], bool]:
        return lambda r: (proxy(r) <= aim) if size_goal else (proxy(r) >= aim)

    def locate(aim: float) -> int:
        """The cut for a proxy aim, deepening the path first when its end does not reach the aim."""
        path.deepen(meets(aim))
        return find_cut(proxy, min(path.order.size, scene.num_splats - 1), aim, size_goal, progress)  # ≥ 1 splat

    correct = 1.0 if size_goal else 0.0  # what the tail does to the proxy: a ratio (size) or a difference (loss)
    if size_goal and compacts:
        first = locate(goal.aim)
        correct = compacted_ratio(first)
        r = locate(goal.aim / correct)
        if abs((scene.num_splats - r) / (scene.num_splats - first) - 1.0) > SIZE_TOLERANCE / 4:
            correct = compacted_ratio(r)  # the corrected cut keeps a share of splats far from the calibrated one
    tail_settings = replace(settings, final_iterations=0)
    probes: list[Probe] = []
    best: tuple[Encoded | Written, EncodeReport] | None = None
    best_probe: Probe | None = None
    for _ in range(MAX_PROBES):
        if not size_goal and not probes:  # a loss: first at the encoder's own point, the one a user knows
            r = min(path.default_end, scene.num_splats - 1)
        else:
            r = locate(_proxy_aim(goal, probes, correct))
        if any(p.cut == r for p in probes):
            # the correction leads back to a cut already tried: the tail's effect varies along the path more
            # than one probe can tell (culling with compensation can even gain); try the encoder's own point
            r = min(path.default_end, scene.num_splats - 1)
            if any(p.cut == r for p in probes):
                break
        t0 = time.perf_counter()
        written, report = compress_scene(path.cut(r), references, evaluation, position_cameras, tail_settings,
                                         iteration=iteration, references_kind=references_kind,
                                         evaluation_kind=evaluation_kind, progress=progress,
                                         carry_cameras=carry_cameras, target=target, after_cull=True,
                                         background=background, view_map=view_map)
        last = report.steps[-1]
        reached = float(last.bytes) if size_goal else base_psnr - last.psnr
        probe = Probe(r, scene.num_splats - r, proxy(r), reached, last.bytes, last.psnr, time.perf_counter() - t0)
        probes.append(probe)
        if goal.met(reached) and (best_probe is None or reached > best_probe.reached):
            best, best_probe = (written, report), probe
        del written, report
        if goal.close(reached) or (goal.met(reached) and r == 0):
            break
        correct = reached / probe.proxy if size_goal else reached - probe.proxy
    summary = {"goal": goal.kind, "target": goal.value, "input_psnr": base_psnr, "input_bytes": base_bytes,
               "order": int(path.order.size), "deepest_dmse_max": path.dmse_max, "cull_seconds": path.seconds,
               "culling_runs": path.reports, "calibrations": calibrations, "probes": [asdict(p) for p in probes]}
    if best is None or best_probe is None:
        raise TargetMissed(_missed_message(goal, probes, path.order.size, scene.num_splats, path.dmse_max))
    encoded, report = best
    cut_step = report.steps[0]
    cut_step.name = f"cull (cut at {best_probe.splats:,} splats)"
    cut_step.seconds = path.seconds
    report.steps.insert(0, StepReport(target.input_step, 0.0, scene.num_splats, base_bytes, base_psnr))
    report.culling = path.reports
    report.settings["final_iterations"] = 0
    report.rate_control = summary | {"chosen": probes.index(best_probe), "reached": best_probe.reached,
                                     "close": goal.close(best_probe.reached)}
    report.seconds = time.perf_counter() - start
    return encoded, report


def _proxy_aim(goal: Goal, probes: list[Probe], correct: float) -> float:
    """The proxy value to aim the next cut at. What a file reaches rises with its proxy (both fall with the cut
    for a size, both rise for a loss), so once one probe lies below the aim and another above it, the aim is
    between them: the point where the line through the nearest two (proxy → reached) meets it (regula falsi,
    which never leaves the bracket). Before that, the last probe's correction (a ratio for size, a difference for
    loss) moves from it by what it reached. A secant through two probes on the same side would extrapolate:
    the tail's effect varies along the path (compensation recovers more the more is culled), and such a step
    can overshoot by far."""
    below = [p for p in probes if p.reached <= goal.aim]
    above = [p for p in probes if p.reached > goal.aim]
    if below and above:
        lo = max(below, key=lambda p: p.reached)
        hi = min(above, key=lambda p: p.reached)
        if hi.reached > lo.reached and hi.proxy != lo.proxy:
            return lo.proxy + (goal.aim - lo.reached) * (hi.proxy - lo.proxy) / (hi.reached - lo.reached)
        return 0.5 * (lo.proxy + hi.proxy)
    return goal.aim / correct if goal.kind == "size" else goal.aim - correct


def _missed_message(goal: Goal, probes: list[Probe], order: int, splats: int, depth: float) -> str:
    if not probes:
        return f"cannot reach {goal.kind} {goal.show(goal.value)}: no cut was tried"
    if goal.kind == "size":
        small = min(probes, key=lambda p: p.reached)
        deepest = small.cut >= min(order, splats - 1)
        where = (f"the deepest cut of culling at ΔMSE_MAX {depth:g}" if deepest
                 else f"the smallest of {len(probes)} tries")
        advice = "ask for more" if small.splats == 1 else "ask for more, or cull deeper with a larger --dmse-max"
        return (f"cannot reach {goal.show(goal.value)}: {where} gave {goal.show(small.reached)} with "
                f"{small.splats:,} of {splats:,} splats; {advice}")
    low = min(probes, key=lambda p: p.reached)
    return (f"cannot lose as little as {goal.show(goal.value)}: the least lossy of {len(probes)} tries lost "
            f"{goal.show(low.reached)} ({low.splats:,} of {splats:,} splats kept); ask for a larger loss, or "
            f"compress without compaction (--no-compact)")

"""Camera frames of a scenario in real time, for the fake camera (``backend: fake, device: sim:...``).

``SimFrameSource(scenario_path, width, height, fps)`` iterates ``(jpeg, true_ns)``: the road
ahead rendered for exposures on the grid ``T0 + (k + 0.41) / fps``, the same grid ``sov
simulate`` uses. ``T0`` is the host time of scenario t = 0: the scenario's own ``t0_ns`` when it
pins one (``sov fake rig`` writes such a scenario, so the camera agrees with the other fakes),
else the ``t0_ns`` given to :meth:`SimFrameSource.start`, else now. Frames start at the later of
that ``t0_ns`` and now. Like a V4L2 capture queue of ``BUFFERS`` buffers, a consumer up to
``BUFFERS - 1`` frames behind real time still gets every frame, late but stamped at its
exposure; further behind, the oldest are lost and the source goes on from the oldest frame
the queue still holds, as a camera drops frames (the consumer sees a long interval).

The costly part is building the road surface and its textures (a tile takes ~0.1 s; the
surface ~0.4 s, seconds on a loaded CPU), so it happens in the constructor, which the fake
camera calls when the recorder opens its devices, before the recording's clock starts, like
a real camera's open: the textures of the first ``AHEAD_S + OPEN_LEAD_S`` seconds are built
there. :meth:`start` (the first frame) then finds them built, and a background thread keeps
every tile up to ``AHEAD_S`` ahead of now built (one built on demand by the frame loop
stalled it by 130-200 ms and cost frames). On a loaded 2-core machine the source built in the
frame loop began 1-4 s late: 9 of 120 frames in a 4 s recording.
"""

from __future__ import annotations

import logging
import math
import threading
import weakref
from dataclasses import replace
from pathlib import Path

from sovkit.errors import ConfigError
from sovkit.sim.devices import CAMERA_PHASE
from sovkit.sim.scenario import load_scenario
from sovkit.sim.world.render import FrameRenderer
from sovkit.sim.world.road import RoadSurface
from sovkit.sim.world.route import TILE_LEN
from sovkit.sim.world.vehicle import SpeedProfile
from sovkit.timebase import now_ns

log = logging.getLogger(__name__)

BUFFERS = 4  # frames a late consumer gets without loss (V4L2 drivers queue 2-4)
AHEAD_S = 1.2  # seconds of road textures kept built ahead of now
OPEN_LEAD_S = 2.0  # the constructor also builds this far past now: open -> first frame may take that long
CLOSE_TIMEOUT_S = 10.0  # close() waits this long for a texture being built


class SimFrameSource:
    """An iterator of (JPEG bytes, true exposure ns on the host timeline), paced by the caller."""

    def __init__(
        self, scenario_path: str | Path, width: int, height: int, fps: float, t0_ns: int | None = None
    ) -> None:
        scenario, _ = load_scenario(scenario_path)
        try:
            camera = replace(scenario.camera, width=width, height=height, fps=fps)
        except ValueError as exc:
            raise ConfigError(f"{scenario_path}: camera {width}x{height}@{fps}: {exc}") from exc
        self.scenario = replace(scenario, camera=camera)
        self.pinned = scenario.t0_ns
        self.t0_ns = t0_ns
        self.period = 1e9 / fps
        self.profile = SpeedProfile(scenario.speed)
        surface = RoadSurface(self.scenario)
        self.route = surface.route
        self.renderer = FrameRenderer(self.scenario, surface, width, height)
        self.skipped = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._started = False
        # the textures of the first frames, before real time counts: from now on a pinned drive,
        # else from scenario t = 0 (the start is then the drive's start)
        t_from = (now_ns() - self.pinned) / 1e9 if self.pinned is not None else 0.0
        self._prefetched = self._at(t_from)
        self._render_at(self._prefetched)  # the first frame's textures, and a warm renderer and encoder
        self._prefetch_to(self._at(t_from + AHEAD_S + OPEN_LEAD_S))

    def start(self, t0_ns: int | None = None) -> SimFrameSource:
        """Start the exposure clock (at the first frame if not called): the cheap half of opening."""
        if self._started:
            return self
        self._started = True
        now = now_ns()
        given = t0_ns if t0_ns is not None else self.t0_ns
        self.t0 = self.pinned if self.pinned is not None else (given if given is not None else now)
        start = max(now, given if given is not None else now)
        self._next = self._slot(start, up=True)
        first_ns = self.exposure_ns(self._next)
        if self._distance(first_ns) > self._prefetched:  # started later than built for: skip the unused tiles
            self._prefetched = self._distance(first_ns)
            self._render_at(self._prefetched)
        self._prefetch_to(self._distance(first_ns + int(AHEAD_S * 1e9)))  # built already unless it started late
        self._next = max(self._next, self._slot(now_ns(), up=True))
        self._thread = threading.Thread(
            target=_prefetch, args=(weakref.ref(self), self._stop), daemon=True, name="sov-sim-camera-prefetch"
        )
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the prefetch thread and wait for it (it also ends when the source is garbage collected).

        Waiting matters: a daemon thread still inside scipy's FFT (C++) when the interpreter exits
        is ended by the interpreter mid-call, which aborts the process ("terminate called without
        an active exception", exit -6) after the log was finished.
        """
        self._stop.set()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout=CLOSE_TIMEOUT_S)
            if th.is_alive():
                log.warning("sim camera: texture thread still running %.0f s after close", CLOSE_TIMEOUT_S)

    def lighting(self, s: float) -> str:
        """Lighting of the segment under the reference point at distance ``s``."""
        return self.route.segment(int(self.route.locate(s)[0])).lighting

    def _slot(self, host_ns: int, *, up: bool) -> int:
        k = (host_ns - self.t0) / self.period - CAMERA_PHASE
        return math.ceil(k) if up else math.floor(k)

    def exposure_ns(self, k: int) -> int:
        """Host time of exposure ``k`` (k = 0 just after scenario t = 0)."""
        return self.t0 + round((k + CAMERA_PHASE) * self.period)

    def __iter__(self) -> SimFrameSource:
        return self

    def __next__(self) -> tuple[bytes, int]:
        if not self._started:
            self.start()
        oldest_queued = self._slot(now_ns(), up=False) - (BUFFERS - 1)
        k = max(self._next, oldest_queued)
        self.skipped += k - self._next
        self._next = k + 1
        true_ns = self.exposure_ns(k)
        return self._render(true_ns), true_ns

    def _distance(self, host_ns: int) -> float:
        return self._at((host_ns - self.t0) / 1e9)

    def _at(self, t_s: float) -> float:
        return float(self.profile.distance(max(t_s, 0.0)))

    def _render(self, true_ns: int) -> bytes:
        return self._render_at(self._distance(true_ns))

    def _render_at(self, s: float) -> bytes:
        return self.renderer.jpeg(self.renderer.render(s, self.lighting(s)))

    def prefetch(self) -> None:
        """Build every texture from the last one built to ``AHEAD_S`` from now (once started)."""
        if not self._started:
            return
        self._prefetch_to(self._distance(now_ns() + int(AHEAD_S * 1e9)))

    def _prefetch_to(self, s_end: float) -> None:
        s = self._prefetched
        while s < s_end and not self._stop.is_set():  # half a tile a step, each with its segment's lighting
            s = min(s + TILE_LEN / 2, s_end)
            self.renderer.prefetch(s, self.lighting(s))
        self._prefetched = max(self._prefetched, s)


def _prefetch(ref: weakref.ref[SimFrameSource], stop: threading.Event) -> None:
    """Keep the textures of the frames up to ``AHEAD_S`` from now built."""
    while not stop.wait(0.25):
        src = ref()
        if src is None:
            return
        src.prefetch()
        del src

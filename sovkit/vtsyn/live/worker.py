"""The live model in a process of its own (``sov record --predict``): no GIL shared with the devices.

:class:`ModelProcess` starts a spawned child that loads a :class:`LiveModel`, warms it up and
lowers its own CPU priority (nice 10: on a busy CPU the recorder's drivers and writer go
first), then answers ``predict`` and ``score`` requests over a pipe. It has the interface of
``LiveModel`` that :class:`sovkit.acquisition.online.OnlinePredictor` uses; only the
predictor's model thread talks to it, one request at a time. A child that fails to load
raises the same one-line error in the parent.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.errors import ConfigError, SovError

F32 = npt.NDArray[np.float32]
NICE = 0  # default nice of the model process (--model-nice): 0 keeps deadlines on a busy CPU; 10 favours devices
START_TIMEOUT_S = 120.0


def _serve(conn: Connection, run: str, options: dict[str, Any], threads: int, nice: int) -> None:
    """The child: load, warm up, then answer requests until ``None``."""
    try:
        import torch

        from sovkit.vtsyn.live.model import LiveModel

        torch.set_num_threads(threads)
        model = LiveModel.from_run(run, **options)
        warm = model.warm_up()
        if nice:
            os.nice(nice)
        conn.send(("ready", {"model_id": model.model_id, "sampler": model.sampler, "steps": model.steps,
                             "length": model.length, "params": model.window_params(), "warm": warm}))  # fmt: skip
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}" if not isinstance(exc, SovError) else str(exc)))
        return
    while True:
        req = conn.recv()
        if req is None:
            return
        try:
            if req[0] == "predict":
                conn.send(("ok", model.predict(req[1], req[2], seed=req[3])))
            else:
                conn.send(("ok", model.score(req[1], req[2])))
        except Exception as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class ModelProcess:
    """A :class:`LiveModel` served by a child process (see the module docstring)."""

    def __init__(self, run: str | Path, *, threads: int = 1, nice: int = NICE, **options: Any) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, str(run), options, threads, nice), name="sov-model",
                                 daemon=True)  # fmt: skip
        self._proc.start()
        child.close()
        if not self._conn.poll(START_TIMEOUT_S):
            self.close()
            raise ConfigError(f"--predict {run}: the model process did not start within {START_TIMEOUT_S:.0f} s")
        try:
            kind, info = self._conn.recv()
        except EOFError as exc:
            raise ConfigError(f"--predict {run}: the model process ended while loading") from exc
        if kind != "ready":
            self.close()
            raise ConfigError(str(info))
        self.model_id: str = info["model_id"]
        self.sampler: str = info["sampler"]
        self.steps: int = info["steps"]
        self.length: int = info["length"]
        self.warm: list[float] = info["warm"]
        self._params: dict[str, Any] = info["params"]

    def window_params(self) -> dict[str, Any]:
        """The alignment parameters of the run's dataset."""
        return dict(self._params)

    def _ask(self, *request: Any) -> Any:
        self._conn.send(request)
        kind, value = self._conn.recv()
        if kind != "ok":
            raise RuntimeError(f"model process: {value}")
        return value

    def predict(self, jpeg: bytes, speed_mps: float, seed: int = 0) -> F32:
        """[3, L] m/s² (computed in the child)."""
        out: F32 = self._ask("predict", jpeg, float(speed_mps), seed)
        return out

    def score(self, predicted: F32, realised: F32) -> dict[str, Any]:
        """freq ssim, RMSE, classes (computed in the child)."""
        out: dict[str, Any] = self._ask("score", predicted, realised)
        return out

    def close(self) -> None:
        """Stop the child."""
        with contextlib.suppress(OSError, ValueError):
            self._conn.send(None)
        self._proc.join(5)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._conn.close()

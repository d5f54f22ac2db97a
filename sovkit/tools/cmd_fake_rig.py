"""``sov fake rig SCENARIO.yaml --rig-out RIG.yaml``: every fake device of a scenario, in real time."""

from __future__ import annotations

import argparse
import json
import threading
from pathlib import Path

from sovkit.sim.scenario import packaged_scenario
from sovkit.tools.signals import on_stop_signal


def run(args: argparse.Namespace) -> int:
    """Start the fakes, write the rig, run until --seconds or SIGINT/SIGTERM, write reports."""
    from sovkit.sim.fakes.rig import FakeRig  # the simulator loads numpy/scipy; only when run

    scenario = Path(args.scenario) if args.scenario else packaged_scenario()
    rig = FakeRig(scenario, args.rig_out, link_dir=args.link_dir, t0_ns=args.t0_ns, lead_s=args.lead)
    done = threading.Event()

    on_stop_signal(done.set)
    rig.start()
    names = ", ".join(rig.fakes)
    print(
        f"fake rig of {rig.scenario.scenario!r}: {names} in {rig.link_dir}; camera renders {rig.scenario_path}; "
        f"t0_ns={rig.t0}; rig -> {args.rig_out}",
        flush=True,
    )
    done.wait(args.seconds)
    result = rig.stop()
    if args.report:
        out = Path(args.report)
        out.mkdir(parents=True, exist_ok=True)
        for name, report in result.reports.items():
            report.save(out / f"{name}.json")
        (out / "rig.json").write_text(json.dumps({"t0_ns": result.t0_ns, "scenario": str(result.scenario_path)}))
    return 0


def add_parser(devices: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``sov fake rig``."""
    p = devices.add_parser(
        "rig",
        help="every fake device of a scenario in real time, and a rig file for `sov record`",
        description="Run the scenario's tire(s) and RTK receiver as fake devices on pseudo-terminals (CAN tires "
        "behind a fake slcan adapter), all driven by the scenario's ground truth from one t0, and write RIG.yaml: "
        "those ports plus the camera as backend fake rendering the scenario. Record it with `sov record RIG.yaml`.",
    )
    p.add_argument("scenario", nargs="?", help="scenario file (YAML); default: the packaged 'default'")
    p.add_argument("--rig-out", required=True, help="where to write the rig file")
    p.add_argument("--link-dir", help="directory for the port links and the pinned scenario (default: beside the rig)")
    p.add_argument("--seconds", type=float, help="stop after this long (default: until interrupted)")
    p.add_argument("--t0-ns", type=int, help="host time of scenario t = 0 (default: now + --lead)")
    p.add_argument("--lead", type=float, default=1.0, help="seconds from now to scenario t = 0 (default 1)")
    p.add_argument("--report", help="directory for JSON reports of everything each fake sent")
    p.set_defaults(func=run)

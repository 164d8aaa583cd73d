"""One call that flies N whoops with Betaflight SITL in the loop: build or find the firmware, start
and configure one SITL per drone (its own port set and working folder), bridge them in lockstep,
and fly through RC. Used by ``viper-sim hil --autopilot betaflight`` and benchmarks/hil_lockstep.py.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from pathlib import Path

import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.mavlink.betaflight_bridge import BetaflightBridge, BetaflightBridgeConfig, free_instances
from viper_sim.mavlink.betaflight_build import find_sitl, missing_reason
from viper_sim.mavlink.betaflight_config import DEFAULT_CLI_FILE, configure_sitl
from viper_sim.mavlink.betaflight_pilot import BetaflightPilot, FlightPlan

# the first SITL instance tried (ports 9001-9004 + 10 i); tests move it so parallel runs do not meet
SEARCH_FROM = 0


@contextlib.contextmanager
def betaflight_fleet(sim, *, cli_file=DEFAULT_CLI_FILE, first_instance: int | None = None, workdir=None,
                     late_timeout_s: float = 0.5, plan: FlightPlan | None = None, log=None, state_source=None,
                     packet_clock: bool | None = None):
    """(bridge, pilot, processes, build) for every drone of ``sim``; every SITL is stopped on leaving.
    The SITLs fly on their packet clock where the build has it (``packet_clock=None``): runs repeat."""
    build = find_sitl()
    if build is None:
        raise ConfigError(missing_reason() + ".")
    first = free_instances(sim.n, SEARCH_FROM) if first_instance is None else first_instance
    procs = []
    with contextlib.ExitStack() as stack:
        root = Path(workdir) if workdir is not None else Path(stack.enter_context(
            tempfile.TemporaryDirectory(prefix="viper-betaflight-")))
        stack.callback(lambda: [p.stop() for p in procs])
        for i in range(sim.n):
            t0 = time.monotonic()
            procs.append(configure_sitl(build, first + i, root / f"sitl{first + i}", cli_file,
                                        packet_clock=packet_clock))
            if log is not None:
                log(f"betaflight[{i}] SITL instance {first + i} configured from {cli_file} and read back "
                    f"({time.monotonic() - t0:.1f} s); ports {procs[-1].ports}")
        # on the packet clock every state packet is answered: wait for each answer however loaded the machine
        strict = all(p.packet_clock for p in procs)
        bridge = stack.enter_context(BetaflightBridge(sim, BetaflightBridgeConfig(
            first_instance=first, late_timeout_s=late_timeout_s, strict_lockstep=strict)))
        yield bridge, BetaflightPilot(bridge, plan, state_source=state_source), procs, build


def square(start, side: float, z: float) -> np.ndarray:
    x, y = float(start[0]), float(start[1])
    return np.array([[x + side, y, z], [x + side, y + side, z], [x, y + side, z], [x, y, z]])


def hil_betaflight(sim, args) -> int:
    """``viper-sim hil --autopilot betaflight``: arm, take off, hover (and fly a square), land."""
    plan = FlightPlan(hover_z=args.height)
    say = lambda m: print(m, flush=True)  # noqa: E731
    with betaflight_fleet(sim, cli_file=args.cli_file or DEFAULT_CLI_FILE, plan=plan, log=say,
                          late_timeout_s=args.late_timeout if args.late_timeout != 0.25 else 0.5) as (br, pilot, _, b):
        say(f"Betaflight {b.info['firmware_version']} SITL ({'lockstep' if b.lockstep else 'free-running'}; "
            f"patches {', '.join(b.info['patches'])}; flags {b.info['flags_hash']})")
        t_wall = time.monotonic()
        status = {"next": time.monotonic() + args.status_every}

        def on_step(bridge):
            if args.status_every > 0 and time.monotonic() >= status["next"]:
                status["next"] += args.status_every
                say("\n".join(bridge.status_lines()))

        try:
            pilot.arm()
            pilot.take_off()
            pilot.run_until(lambda: pilot.done.all(), 15.0, on_step)
            if args.square:
                pos = sim.truth().position
                pilot.fly([square(p, args.square, args.height) for p in pos])
                pilot.run_until(lambda: pilot.done.all(), 60.0, on_step)
            hold = args.duration if args.duration is not None else float("inf")
            pilot.run_until(lambda: False, hold, on_step)
        except KeyboardInterrupt:
            pass
        pilot.land()
        pilot.run_until(lambda: all(p == "landed" for p in pilot.phase), 15.0, on_step)
        wall = time.monotonic() - t_wall
        say("\n".join(br.status_lines()))
        late = sum(v.stats.late_steps for v in br.vehicles)
        say(f"betaflight: {br.steps} lockstep steps in {wall:.1f} s wall: {br.steps / wall:.0f} steps/s, "
            f"real-time factor {br.steps * br.config.step_s / wall:.2f}, late steps {late}")
    return 0


__all__ = ["betaflight_fleet", "hil_betaflight", "square"]

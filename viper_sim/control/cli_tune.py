"""``viper-sim tune step|track|sweep``: controller tuning from the command line."""

from __future__ import annotations

import argparse
from pathlib import Path

from viper_sim.cli_args import check_work, float_in, output_dir
from viper_sim.control import tuning
from viper_sim.control.config import CONTROLLER_KINDS, load_gains
from viper_sim.control.trajectories import PATHS, PathReference
from viper_sim.io_atomic import write_json_atomic
from viper_sim.sim.airframe import AIRFRAMES

# Work limits, checked before a flight starts: simulated seconds of one test (and of a whole sweep)
# and physics steps (the --dt 1e-7 case: days of computing for a 4 s test).
MAX_TEST_SECONDS = 600.0
MAX_SWEEP_SECONDS = 3600.0
MAX_STEPS = 2_000_000
SETTLE_S = 1.0  # tuning's hover before each test


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--airframe", default="crazyflie2", choices=AIRFRAMES)
    p.add_argument("--controller", default="pid", choices=CONTROLLER_KINDS)
    p.add_argument("--gains", help="gain YAML (default: controllers/<airframe>_<controller>.yaml)")
    p.add_argument("--dt", type=float_in(1e-4, 0.02), default=0.002, help="physics timestep, s (default 0.002)")
    p.add_argument("--height", type=float_in(0.1, 20), default=1.0, help="hover height, m")
    p.add_argument("--out", type=output_dir, required=True, help="output folder (metrics JSON and plot PNG)")


def register(subparsers) -> None:
    tune = subparsers.add_parser("tune", help="tune controllers: step response, path tracking, gain sweeps")
    sub = tune.add_subparsers(dest="tune_command", metavar="TEST")
    sub.required = True
    s = sub.add_parser("step", help="step response: rise time, overshoot, settling time, steady-state error")
    _common(s)
    s.add_argument("--axis", default="x", choices=tuple(tuning.AXES))
    s.add_argument("--size", type=float_in(-10, 10), default=0.5, help="step size, m (non-zero)")
    s.add_argument("--duration", type=float_in(0.1, MAX_TEST_SECONDS), default=4.0, help="seconds after the step")
    s.add_argument(
        "--band",
        type=float_in(0, 100, lo_open=True, hi_open=True),
        default=5.0,
        help="settling band, percent of the step",
    )
    s.set_defaults(func=_step)
    t = sub.add_parser("track", help="RMSE over a square or figure-eight at a given speed")
    _common(t)
    t.add_argument("--path", default="square", choices=PATHS)
    t.add_argument("--speed", type=float_in(0.01, 20), default=0.5, help="m/s")
    t.add_argument("--size", type=float_in(0.05, 50), default=1.0, help="square side / figure-eight width, m")
    t.add_argument("--laps", type=float_in(0, 100, lo_open=True), default=1.0)
    t.set_defaults(func=_track)
    w = sub.add_parser("sweep", help="run step or track over a grid of gains, ranked")
    _common(w)
    w.add_argument("--grid", required=True, help="YAML file, or inline 'attitude.kp.xy=6,8,10;rate.kp.xy=200,250'")
    w.add_argument("--test", default="step", choices=("step", "track"))
    w.add_argument("--axis", default="x", choices=tuple(tuning.AXES))
    w.add_argument(
        "--size", type=float_in(-10, 10), default=None, help="step size (m, default 0.5) or path size (m, default 1.0)"
    )
    w.add_argument("--path", default="square", choices=PATHS)
    w.add_argument("--speed", type=float_in(0.01, 20), default=0.5)
    w.add_argument(
        "--max-overshoot", type=float_in(0, 1000), default=10.0, help="step: percent allowed for the first rank group"
    )
    w.set_defaults(func=_sweep)


def _gains(args):
    return load_gains(args.gains) if args.gains else None


def _test_seconds(args, test: str, size: float) -> float:
    """Simulated seconds of one test with these options (hover included)."""
    if test == "step":
        return SETTLE_S + args.duration
    ref = PathReference(args.path, args.speed, abs(size), [[0.0, 0.0, args.height]])
    return SETTLE_S + ref.lead_in + getattr(args, "laps", 1.0) * ref.period


def _check(args, test: str, size: float, runs: int = 1) -> Path:
    """Refuse a test (or sweep of ``runs`` tests) beyond the work limits, before it starts."""
    seconds = _test_seconds(args, test, size)
    if test == "track" and seconds > MAX_TEST_SECONDS:
        check_work(
            "one track test", seconds, MAX_TEST_SECONDS, "simulated seconds", "lower --laps or --size, or raise --speed"
        )
    check_work("the test", seconds / args.dt, MAX_STEPS, "physics steps", "raise --dt or shorten the test")
    check_work("the sweep", runs * seconds, MAX_SWEEP_SECONDS, "simulated seconds", "use a smaller --grid")
    return Path(args.out)


def _step(args) -> int:
    out = _check(args, "step", args.size)
    r = tuning.step_test(
        args.airframe,
        args.controller,
        args.axis,
        args.size,
        duration=args.duration,
        dt=args.dt,
        gains=_gains(args),
        height=args.height,
        band=args.band / 100,
    )
    stem = f"step_{args.airframe}_{args.controller}_{args.axis}"
    write_json_atomic(
        out / f"{stem}.json",
        {
            "airframe": args.airframe,
            "controller": args.controller,
            "axis": args.axis,
            "size_m": args.size,
            "dt_s": args.dt,
            **r.metrics,
        },
    )
    tuning.plot_step(r, out / f"{stem}.png")
    m = r.metrics
    print(
        f"{args.airframe}/{args.controller} {args.size:g} m step in {args.axis}: rise {m['rise_time_s']:.3f} s, "
        f"overshoot {m['overshoot_pct']:.2f} %, settling ({m['settling_band_pct']:g} %) {m['settling_time_s']:.3f} s, "
        f"steady-state error {m['steady_state_error_m'] * 1000:.2f} mm"
    )
    print(f"wrote {out / (stem + '.json')} and {out / (stem + '.png')}")
    return 0


def _track(args) -> int:
    out = _check(args, "track", args.size)
    r = tuning.track_test(
        args.airframe,
        args.controller,
        args.path,
        args.speed,
        size=args.size,
        laps=args.laps,
        dt=args.dt,
        gains=_gains(args),
        height=args.height,
    )
    stem = f"track_{args.airframe}_{args.controller}_{args.path}"
    write_json_atomic(
        out / f"{stem}.json",
        {
            "airframe": args.airframe,
            "controller": args.controller,
            "path": args.path,
            "speed_m_s": args.speed,
            "size_m": args.size,
            "dt_s": args.dt,
            **r.metrics,
        },
    )
    tuning.plot_track(r, out / f"{stem}.png")
    m = r.metrics
    print(
        f"{args.airframe}/{args.controller} {args.path} at {args.speed:g} m/s: rmse x {m['rmse_x_m'] * 100:.2f} cm, "
        f"y {m['rmse_y_m'] * 100:.2f} cm, z {m['rmse_z_m'] * 100:.2f} cm, 3D {m['rmse_m'] * 100:.2f} cm, "
        f"max {m['max_error_m'] * 100:.2f} cm"
    )
    print(f"wrote {out / (stem + '.json')} and {out / (stem + '.png')}")
    return 0


def _sweep(args) -> int:
    grid = tuning.parse_grid(args.grid)
    runs = 1
    for values in grid.values():
        runs *= len(values)
    default_size = 0.5 if args.test == "step" else 1.0
    if args.test == "step":
        args.duration = 4.0  # tuning.sweep's step test keeps step_test's default window
    out = _check(args, args.test, args.size if args.size is not None else default_size, runs)
    if args.test == "step":
        kw = dict(axis=args.axis, size=args.size if args.size is not None else 0.5, dt=args.dt, height=args.height)
    else:
        kw = dict(
            path=args.path,
            speed=args.speed,
            size=args.size if args.size is not None else 1.0,
            dt=args.dt,
            height=args.height,
        )
    rows = tuning.sweep(
        args.airframe, args.controller, grid, args.test, base=_gains(args), max_overshoot=args.max_overshoot, **kw
    )
    stem = f"sweep_{args.airframe}_{args.controller}_{args.test}"
    tuning.write_table(rows, out / f"{stem}.csv")
    keys = list(grid)
    if args.test == "step":
        cols = [("settling_time_s", "settle s"), ("overshoot_pct", "overshoot %"), ("rise_time_s", "rise s")]
    else:
        cols = [("rmse_m", "rmse m"), ("max_error_m", "max m")]
    print("rank  " + "  ".join(f"{k:>16}" for k in keys) + "  " + "  ".join(f"{c[1]:>12}" for c in cols))
    for r in rows:
        print(
            f"{r['rank']:>4}  "
            + "  ".join(f"{r[k]:>16g}" for k in keys)
            + "  "
            + "  ".join(f"{r[c[0]]:>12.4f}" for c in cols)
            + ("  CRASHED" if r.get("crashed") else "")
        )
    print(f"wrote {out / (stem + '.csv')}")
    return 0

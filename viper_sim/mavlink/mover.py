"""The ``mavlink`` fidelity's mover: a mission's next viewpoints through the hand-off to simulated or real vehicles.

It plays the episode layer's mover contract (``start``, ``move``, ``close``; ``viper_sim.episode``)
and adds what a flight with vehicles the toolkit may not have started needs:

- ``locate(layout, start_nodes)``, called before the world is reset: with ``vehicles.align:
  vehicles`` it connects, measures where the vehicles stand and returns the viewpoint nodes nearest
  them (one each) as the team's starts;
- ``start``: connect, measure the frame (``vehicles.align``: starts, vehicles or origin;
  ``align.py``), refuse in one sentence when a vehicle stands off its start, take off, and fly each
  vehicle onto its start viewpoint (a checked segment) when it is not on it already;
- every failure ends the mission with its name (``timeout``, ``crash``, ``link_lost``,
  ``refused``) and one sentence; ``close`` lands, and a vehicle still armed after the landing
  timeout is ``landing["ok"] = False`` with the command that disarms it;
- ``report_extras()``: the frame (transform, each vehicle's measured offset), the autopilots, the
  landing, and whether this was a dry run; ``measures_truth``: whether a true position was read
  (simulated vehicles that flew), else drift is "not measured" (``drift_why``) rather than 0.

``vehicles.kind: simulated`` starts simulated vehicles on the mission's starts (``model``:
kinematic or mujoco; ``autopilot``: px4 or ardupilot); ``real`` connects to ``vehicles.endpoints``.
``vehicles.dry_run`` checks every step's plan in the frame of the mission's starts and flies nothing.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from viper_sim.episode.runner import Arrival
from viper_sim.errors import ConfigError, LinkError, PlanRefused
from viper_sim.mavlink.align import Alignment
from viper_sim.mavlink.arena import ArenaFrame
from viper_sim.mavlink.frames import GeodeticHome
from viper_sim.mavlink.handoff import Handoff, LandFailed
from viper_sim.mavlink.safety import SafetyLimits


def alignment_of(v) -> Alignment:
    """The ``Alignment`` a mission's ``vehicles`` block asks for."""
    home = GeodeticHome() if v.geodetic_origin is None else GeodeticHome(*v.geodetic_origin)
    return Alignment(v.align, tolerance_m=v.align_tolerance_m, geodetic_origin=home, origin_map_xy=v.origin_xy,
                     origin_heading_deg=v.origin_heading_deg)


def snap_to_viewpoints(layout, xy_map: np.ndarray) -> np.ndarray:
    """One distinct viewpoint node per point, nearest first (the closest pair is settled first)."""
    valid = np.flatnonzero(layout.valid)
    d = np.linalg.norm(layout.xy[valid][None, :, :] - np.asarray(xy_map, float)[:, None, :2], axis=2)
    nodes = np.full(len(d), -1)
    for flat in np.argsort(d, axis=None, kind="stable"):
        i, k = divmod(int(flat), d.shape[1])
        if nodes[i] < 0 and valid[k] not in nodes:
            nodes[i] = valid[k]
        if (nodes >= 0).all():
            break
    return nodes.astype(np.int64)


class MavlinkMover:
    """See the module docstring."""

    teleports = False
    name = "mavlink"

    def __init__(self, checked, seed: int, tlog_dir=None):
        self.spec, self.occ, self.seed = checked.spec, checked.occ, int(seed)
        self.tlog_dir = None if tlog_dir is None else Path(tlog_dir)
        self.timings = {"mavlink": 0.0}
        self.fleet = self.handoff = None
        self.frame: ArenaFrame | None = None
        self.traj_t: list[float] = []
        self.traj_true: list[np.ndarray] = []
        self.traj_believed: list[np.ndarray] = []
        self._t_flown = 0.0
        self._moves = 0
        self._pending: tuple[str, str] | None = None   # an end found before start (locate): said at start
        self.frame_record: dict | None = None
        self.landing: dict | None = None
        self.crash_events: list = []   # a simulated MuJoCo vehicle's contacts (the summary's crashes), kept at close
        self._truth_read = False   # a simulated vehicle's true position was read: drift is measured

    def _key(self) -> bytes | None:
        k = self.spec.vehicles.signing_key
        if k is None:
            return None
        try:
            return bytes.fromhex(k)
        except ValueError:
            raise ConfigError(f"vehicles.signing_key must be hex digits (32 bytes: 64 digits), got {k!r}.") from None

    # ---------------------------------------------------------------- set-up
    def _open(self, endpoints: list[str], frame: ArenaFrame | None) -> None:
        v, fl = self.spec.vehicles, self.spec.flight
        limits = SafetyLimits(margin_m=v.safety_margin_m, alt_min_m=v.alt_min_m, alt_max_m=v.alt_max_m)
        if self.tlog_dir is not None:
            self.tlog_dir.mkdir(parents=True, exist_ok=True)
        self.handoff = Handoff(endpoints, occupancy_map=self.occ, frame=frame, arena_scale=fl.arena_scale,
                               limits=limits, mode=v.mode, altitude_m=fl.altitude_m,
                               acceptance_radius_m=fl.acceptance_radius_m, step_timeout_s=fl.step_timeout_s,
                               signing_key=self._key(), tlog_dir=self.tlog_dir, land_timeout_s=v.land_timeout_s)

    def _real_endpoints(self) -> list[str]:
        v = self.spec.vehicles
        if v.kind == "real":
            return list(v.endpoints)
        return [f"udpin:127.0.0.1:{v.port_base + i}" for i in range(self.spec.team.size)]

    def _align(self, starts_map_xy) -> None:
        h, v = self.handoff, self.spec.vehicles
        # the toolkit's own simulated vehicles stand on the starts, each with its take-off frame: measured as such
        alignment = alignment_of(v) if v.kind == "real" else Alignment("starts", tolerance_m=v.align_tolerance_m)
        team = h.align(alignment, starts_map_xy)
        self.frame = h.frame
        self.frame_record = team.to_dict()
        self.frame_record["autopilots"] = h.autopilots()

    def locate(self, layout, start_nodes):
        """With ``vehicles.align: vehicles`` (real vehicles): the viewpoint nodes nearest where they stand."""
        v = self.spec.vehicles
        if v.kind != "real" or v.dry_run or v.align != "vehicles":
            return start_nodes
        t0 = time.perf_counter()
        try:
            self._open(self._real_endpoints(), None)
            self.handoff.connect(self.spec.flight.step_timeout_s)
            self._align(None)
            return snap_to_viewpoints(layout, self.handoff.aligned.measured_map)
        except LinkError as exc:
            self._pending = (getattr(exc, "end", "link_lost"), str(exc))
        except PlanRefused as exc:
            self._pending = ("refused", str(exc))
        finally:
            self.timings["mavlink"] += time.perf_counter() - t0
        return start_nodes

    def start(self, start_xy: np.ndarray) -> Arrival:
        sp, v, fl = self.spec, self.spec.vehicles, self.spec.flight
        n = sp.team.size
        t0 = time.perf_counter()
        start_xy = np.asarray(start_xy, float)
        self._here = start_xy.copy()
        if self._pending is not None:
            return self._arrival(t0, *self._pending)
        scaled = ArenaFrame(fl.arena_scale)
        starts_arena = np.c_[scaled.map_to_arena(start_xy), np.zeros(n)]
        try:
            if v.dry_run:   # no link: the frame is the mission's starts, assumed, not measured
                self._open(self._real_endpoints(), ArenaFrame(scaled.arena_scale, starts_arena))
                self.frame = self.handoff.frame
                self.frame_record = {"method": "assumed (dry run: nothing measured)", **self.frame.to_dict()}
                return self._arrival(t0)
            if self.handoff is None:
                if v.kind == "simulated":
                    from viper_sim.mavlink.vehicle import start_fleet

                    self.fleet = start_fleet(n, airframe=sp.team.airframe, model=v.model, port_base=v.port_base,
                                             occupancy_map=self.occ, starts_enu=starts_arena, speed="max",
                                             gcs_port=v.gcs_port, signing_key=self._key(), seed=self.seed,
                                             arena_scale=fl.arena_scale, wall_height=fl.wall_height_m,
                                             alt_max_m=v.alt_max_m, autopilot=v.autopilot)
                    endpoints = [f"udpin:127.0.0.1:{p}" for p in self.fleet.ports()]
                else:
                    endpoints = self._real_endpoints()
                self._open(endpoints, None)
                self.handoff.connect(fl.step_timeout_s)
            if self.frame is None:
                self._align(start_xy)
            self.handoff.takeoff()
            here = self.handoff.positions_map_enu()[:, :2]
            if (np.linalg.norm(here - start_xy, axis=1) * fl.arena_scale > fl.acceptance_radius_m).any():
                self.handoff.fly_to(start_xy)   # onto the start viewpoints (a checked segment)
        except ConfigError as exc:   # e.g. a simulated MuJoCo drone whose start touches a wall
            return self._arrival(t0, "refused", f"the vehicles were refused at start: {exc}")
        except PlanRefused as exc:   # the frame (align ...) or the take-off's safety check
            where = "at connection" if str(exc).startswith("align") else "take-off refused"
            return self._arrival(t0, "refused", f"{where}: {exc}")
        except LinkError as exc:
            return self._arrival(t0, getattr(exc, "end", "link_lost"), f"at take-off: {exc}")
        finally:
            self.timings["mavlink"] += time.perf_counter() - t0
        return self._arrival(t0)

    # ---------------------------------------------------------------- flying
    def _arrival(self, t0: float, end: str | None = None, detail: str = "", sent=None) -> Arrival:
        if self.spec.vehicles.dry_run or self.handoff is None or self.frame is None:
            believed = true = self._here if sent is None else np.asarray(sent, float)
        else:
            try:
                believed = self.handoff.positions_map_enu()[:, :2]
            except (LinkError, TypeError, ValueError):  # no telemetry yet (a link lost before the first position)
                believed = self._here
            true = self.frame.arena_to_map(self.fleet.truth_positions_enu())[:, :2] if self.fleet else believed
            self._truth_read = self._truth_read or self.fleet is not None
        dt = time.perf_counter() - t0
        self._t_flown += dt
        s, alt = self.spec.flight.arena_scale, self.spec.flight.altitude_m
        self.traj_t.append(self._t_flown)
        self.traj_true.append(np.c_[np.asarray(true) * s, np.full(len(true), alt)])
        self.traj_believed.append(np.c_[np.asarray(believed) * s, np.full(len(believed), alt)])
        self._here = np.asarray(believed, float).copy()
        return Arrival(np.asarray(true, float).copy(), np.asarray(believed, float).copy(), dt, end, detail)

    def move(self, targets_xy: np.ndarray, hold: np.ndarray) -> Arrival:
        self._moves += 1
        targets = np.asarray(targets_xy, float).copy()
        targets[np.asarray(hold, bool)] = self._here[np.asarray(hold, bool)]
        t0 = time.perf_counter()
        alt = self.spec.flight.altitude_m
        try:
            if self.spec.vehicles.dry_run:
                plan = [np.array([[*self._here[i], alt], [*targets[i], alt]]) for i in range(len(targets))]
                self.handoff.dry_run(plan)
                return self._arrival(t0, sent=targets)
            self.handoff.fly_to(targets)
            return self._arrival(t0)
        except PlanRefused as exc:
            return self._arrival(t0, "refused", f"step {self._moves}: the hand-off refused the plan: {exc}")
        except LinkError as exc:
            return self._arrival(t0, getattr(exc, "end", "link_lost"), f"step {self._moves}: {exc}")
        finally:
            self.timings["mavlink"] += time.perf_counter() - t0

    # ---------------------------------------------------------------- the report
    @property
    def measures_truth(self) -> bool:
        return self._truth_read

    @property
    def drift_why(self) -> str:
        """Why drift is not measured, when it is not."""
        v = self.spec.vehicles
        if v.dry_run:
            return "a dry run: nothing flew"
        if v.kind == "real":
            return ("real vehicles report only their own estimate (telemetry); no independent position to compare "
                    "it with")
        return "the simulated vehicles never flew"

    def tlog_files(self) -> list[str]:
        if self.tlog_dir is None or not self.tlog_dir.is_dir():
            return []
        return sorted(str(p.relative_to(self.tlog_dir.parent)) for p in self.tlog_dir.glob("*.tlog"))

    def report_extras(self) -> dict:
        """What the summary records of this flight: dry run or not, the frame, the landing."""
        return {"dry_run": bool(self.spec.vehicles.dry_run), "vehicles_frame": self.frame_record,
                "landing": self.landing}

    def close(self) -> None:
        t0 = time.perf_counter()
        try:
            h = self.handoff
            if h is not None and not self.spec.vehicles.dry_run and h.frame is not None and any(
                    v.armed for v in h.vehicles):
                try:
                    h.land()
                    self.landing = {"ok": True}
                except LandFailed as exc:   # said in the report, with the command that disarms each one
                    self.landing = {"ok": False, "detail": str(exc), "disarm_commands": exc.disarm_commands}
                except LinkError as exc:
                    self.landing = {"ok": False, "detail": str(exc), "disarm_commands": []}
            if h is not None:
                h.close()
        finally:
            if self.fleet is not None:
                self.fleet.stop()
                sim = getattr(self.fleet.model, "sim", None)   # MuJoCo vehicles record what they touched
                self.crash_events = list(getattr(sim, "crash_events", []))
            self.handoff = self.fleet = None
            self.timings["mavlink"] += time.perf_counter() - t0


__all__ = ["MavlinkMover", "alignment_of", "snap_to_viewpoints"]

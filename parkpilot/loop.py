"""The one tick that every drive runs, simulated or real:

    vehicle.read() -> estimator -> every driver present -> Supervisor -> vehicle.write() -> recorder

The drivers are the person (the keyboard in the app; pedals and wheel on a real car) and at most one
autonomous driver (the scripted expert or the model's PolicyDriver). Every tick the loop asks each of
them, whatever the mode, and hands all their commands to the `Supervisor` (parkpilot/safety), which
alone decides the mode and the one command that reaches `vehicle.write()`. A driver that raises gives
no command this tick (the supervisor handles it: a missing autonomous command soft-stops an engaged
car); the exception is kept on the tick (`Tick.errors`) for the episode runner, never re-raised.

Engagement: a person engages with a toggle (Tab in the app: `step(engage=True)` on the tick after the
press). Headless runs with no person (collection, evaluation) pass `auto_engage=True`: the loop presses
the toggle for them every `AUTO_ENGAGE_PERIOD_S` while the supervisor is in manual, so the autonomy is
engaged by the same checks a person's request goes through (a state, fresh sensors, an EKF within its
bounds, a plan) as soon as they pass, and again after a soft stop has handed back. Each refusal is an
`engage_refused` event with its reasons, like a person's.

The loop knows nothing of which vehicle it has. Ground truth (simulator only) is passed to the recorder
marked as such, for labels and metrics; no driver sees it."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from parkpilot.safety.supervisor import Mode, MpcStatus, Supervisor, SupervisorInputs, SupervisorOutput
from parkpilot.types import Command, EgoState, Gear, SensorBundle, Slot, VehicleTruth

ROLE_PERSON = "person"           # the keyboard / the real car's pedals and wheel
ROLE_AUTONOMY = "autonomy"       # the expert or the policy
AUTO_ENGAGE_PERIOD_S = 0.2       # headless: how often the loop presses the engage toggle while manual
STREAMS = ("imu", "wheel_speed", "steering", "pedals", "gear", "gnss", "ultrasonic")


class Driver(Protocol):
    name: str
    role: str                    # ROLE_PERSON | ROLE_AUTONOMY (default: autonomy)

    def act(self, ego: EgoState, bundle: SensorBundle) -> Command:
        ...


class Estimator(Protocol):
    def process(self, bundle: SensorBundle) -> EgoState | None:
        """The state estimate, or None while the estimator has none yet (the EKF before its first fix)."""
        ...


@dataclass(frozen=True)
class PlanStatus:
    """What an autonomous driver tells the supervisor about its plan each tick."""

    plan_t: float | None                 # time of the observation the plan was made from; None: no plan
    points: np.ndarray | None = None     # (N, 2) the plan in the CURRENT ego frame (emergency sweep)
    mpc_status: str = MpcStatus.OK
    # the expert's plan as a timed trajectory plus this tick's perturbation (types.ExpertPlan; recorded on
    # /planning/expert_plan for the dataset's `expert_plan` labels; drivers/perturb.py); the supervisor
    # does not read it
    expert_plan: Any = None
    # the model's latest scene description (drivers/policy.py; None: none generated yet); recorded on
    # /planning/description when it changes
    description: str | None = None


def mpc_status_of(last_status: str) -> str:
    """The MPC's last_status as the supervisor reads it: a reused plan is its fallback, a brake is
    beyond it; everything else (solved, held, stop, shift, presteer, done, idle) is fine."""
    if last_status == "brake":
        return MpcStatus.FAILED
    if last_status == "reused":
        return MpcStatus.FALLBACK
    return MpcStatus.OK


# Until the estimator has a state there is nothing to drive from: the car stands still in park.
HOLD = Command(0.0, 0.0, 1.0, Gear.P)


@dataclass
class Tick:
    t: float
    bundle: SensorBundle
    ego: EgoState | None                 # None until the estimator has its first state
    commands: dict[str, Command]         # what each driver asked for (recorded as /command/<name>)
    final: Command                       # what the supervisor sent to the car
    mode: str                            # the supervisor's mode after this tick (Mode value)
    truth: VehicleTruth | None = None
    collisions: list = field(default_factory=list)
    supervisor: SupervisorOutput | None = None
    events: list[dict] = field(default_factory=list)     # the supervisor's events this tick (to_dict)
    plan: PlanStatus | None = None
    errors: dict[str, BaseException] = field(default_factory=dict)   # driver name -> what it raised
    timings_ms: dict[str, float] = field(default_factory=dict)      # driver names, "supervisor"


class DriveLoop:
    """`DriveLoop(vehicle, estimator, *drivers, supervisor=..., recorder=..., goal=..., auto_engage=...)`.

    Drivers are sorted by their `role` attribute (ROLE_PERSON or ROLE_AUTONOMY, the default); at most
    one of each. `supervisor`: one per drive (default: Supervisor(params=vehicle.params)); the loop
    resets it when built. `mode` is accepted for older callers and ignored: the supervisor decides."""

    def __init__(self, vehicle, estimator: Estimator, *drivers, recorder=None, goal: Slot | None = None,
                 supervisor: Supervisor | None = None, auto_engage: bool = False, mode: str | None = None):
        self.vehicle, self.estimator, self.recorder, self.goal = vehicle, estimator, recorder, goal
        self.person = self.autonomy = None
        for d in drivers:
            if d is None:
                continue
            role = getattr(d, "role", ROLE_AUTONOMY)
            if role == ROLE_PERSON and self.person is None:
                self.person = d
            elif role == ROLE_AUTONOMY and self.autonomy is None:
                self.autonomy = d
            else:
                raise ValueError(f"DriveLoop takes at most one driver per role; got a second {role!r}: {d.name}")
        self.supervisor = supervisor if supervisor is not None else Supervisor(params=vehicle.params)
        self.supervisor.reset()
        self.auto_engage = auto_engage
        self.mode = self.supervisor.mode.value
        self.last: Tick | None = None
        self.stream_times: dict[str, float] = {}
        self.ultrasonic: tuple[float, ...] = ()
        self._engage_level = False
        self._auto_last = -math.inf

    @property
    def driver(self):
        """The autonomous driver if there is one, else the person (older callers used one driver)."""
        return self.autonomy if self.autonomy is not None else self.person

    def step(self, keys: list[Any] = (), *, engage: bool = False) -> Tick:
        """One tick. `keys`: key events to record with it; `engage`: the person pressed the engage
        toggle since the last tick (one press = one True)."""
        bundle = self.vehicle.read()
        for name in STREAMS:
            samples = getattr(bundle, name)
            if samples:
                self.stream_times[name] = float(samples[-1].t)
        if bundle.ultrasonic:
            self.ultrasonic = tuple(bundle.ultrasonic[-1].ranges)
        ego = self.estimator.process(bundle)
        commands: dict[str, Command] = {}
        errors: dict[str, BaseException] = {}
        timings: dict[str, float] = {}
        plan = None
        person_cmd = auto_cmd = None
        touch = {"brake": False, "steer": False, "throttle": False, "gear": False}
        if ego is not None:
            if self.person is not None:
                person_cmd = self._ask(self.person, ego, bundle, errors, timings)
                if person_cmd is not None:
                    commands[self.person.name] = person_cmd
                touching = getattr(self.person, "touching", None)
                if touching is not None:
                    touch.update(touching())
            if self.autonomy is not None:
                auto_cmd = self._ask(self.autonomy, ego, bundle, errors, timings)
                if auto_cmd is not None:
                    commands[self.autonomy.name] = auto_cmd
                status = getattr(self.autonomy, "plan_status", None)
                if status is not None:
                    try:
                        plan = status(ego)
                    except Exception as exc:          # a broken status is no plan
                        errors[self.autonomy.name + ".plan_status"] = exc
        request = bool(engage)
        if self.auto_engage and self.supervisor.mode == Mode.MANUAL and bundle.t - self._auto_last \
                >= AUTO_ENGAGE_PERIOD_S - 1e-9 and not self._engage_level:
            request = True
            self._auto_last = bundle.t
        # The supervisor acts on the rising edge of a level: a press is True for one tick, then False.
        level = request and not self._engage_level
        self._engage_level = level
        # A CAN car (vehicle/can.py) reports its integrity faults and the person's raw pedals and torque.
        raw = getattr(self.vehicle, "driver_inputs", None)
        t0 = time.perf_counter()
        out = self.supervisor.step(SupervisorInputs(
            t=bundle.t, ego=ego, driver_command=person_cmd, driver_brake=touch["brake"],
            driver_steer=touch["steer"], driver_throttle=touch["throttle"], driver_gear=touch["gear"],
            engage_request=level, auto_command=auto_cmd,
            plan_t=plan.plan_t if plan is not None else None,
            plan_points=plan.points if plan is not None else None,
            mpc_status=plan.mpc_status if plan is not None else MpcStatus.OK,
            stream_times=dict(self.stream_times), ultrasonic_ranges=self.ultrasonic,
            faults=tuple(getattr(self.vehicle, "faults", ())),
            brake_pedal=raw.supervisor_brake if raw is not None else None,
            steer_torque=raw.steer_torque if raw is not None else None,
            throttle_pedal=raw.throttle_pedal if raw is not None else None))
        timings["supervisor"] = (time.perf_counter() - t0) * 1e3
        final = out.command
        set_state = getattr(self.vehicle, "set_autonomy_state", None)
        if set_state is not None:             # a CAN car: the heartbeat and the enable bits follow the mode
            set_state(out.mode.value)
        self.vehicle.write(final)
        self.mode = out.mode.value
        follow = getattr(self.person, "follow", None)
        if follow is not None and ego is not None and out.mode in (Mode.ENGAGED, Mode.SOFT_STOP):
            follow(ego, final)       # the keyboard's wheel and gear follow the car: a takeover starts there
        events = [e.to_dict() for e in out.events]
        truth = self.vehicle.truth() if hasattr(self.vehicle, "truth") else None
        collisions = list(getattr(self.vehicle, "new_collisions", []))
        tick = Tick(bundle.t, bundle, ego, commands, final, self.mode, truth, collisions, out, events, plan,
                    errors, timings)
        if self.recorder is not None:
            kwargs = dict(bundle=bundle, ego=ego, commands=commands, final=final, mode=self.mode, truth=truth,
                          keys=list(keys))
            if events:
                kwargs["events"] = events
            if plan is not None and (plan.points is not None or plan.description):
                kwargs["plan"] = plan            # for Foxglove (/planning/trajectory, /planning/description)
            if plan is not None and plan.expert_plan is not None:
                kwargs["expert_plan"] = plan.expert_plan
            frames = getattr(self.vehicle, "tick_frames", None)    # a CAN car: this tick's raw frames
            if frames is not None:
                kwargs["can_frames"] = frames()
            self.recorder.write_tick(bundle.t, **kwargs)
        self.last = tick
        return tick

    @staticmethod
    def _ask(driver, ego, bundle, errors, timings) -> Command | None:
        t0 = time.perf_counter()
        try:
            return driver.act(ego, bundle)
        except Exception as exc:      # a fault the supervisor handles, never a crash
            errors[driver.name] = exc
            return None
        finally:
            timings[driver.name] = (time.perf_counter() - t0) * 1e3

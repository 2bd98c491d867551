"""One closed-loop episode in-process: the companion's Pilot against the truth vehicle.

This is the single implementation behind ``simbridge episode`` and every episode of
``simbridge sweep``; the MAVLink lockstep run reproduces it (``wire_float32=True`` applies the
wire's float32 quantisation to observations and commands, as MAVLink does).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.config import ModelKind, PilotConfig
from companion.model import PARAM_NAMES, DisturbanceKind, paper_matrices
from companion.pilot import Pilot, StepRecord
from simbridge.physics import TruthVehicle, stage_cost
from simbridge.scenario import Scenario, episode_streams

__all__ = ["EpisodeResult", "run_episode", "percentiles_us", "STATE_BOX"]

#: The MPC's state box |x|,|y| <= 10 m, |v| <= 2 m/s, to report how often the truth leaves it.
STATE_BOX = np.array([10.0, 10.0, 2.0, 2.0])


def percentiles_us(seconds: list[float] | np.ndarray) -> dict[str, float | None]:
    """p50/p99/max of durations given in seconds, in microseconds (None when empty)."""
    arr = np.asarray(seconds, dtype=float) * 1e6
    if arr.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {
        "p50": float(np.percentile(arr, 50)),
        "p99": float(np.percentile(arr, 99)),
        "max": float(arr.max()),
    }


@dataclass
class EpisodeResult:
    """Everything an episode measured; ``summary()`` is the JSON-able view."""

    scenario: Scenario
    model: ModelKind
    state_estimator: str
    seed: int
    reached: bool
    failed: bool
    steps: int
    cost: float
    wall_s: float
    model_error: float | None
    disturbance_detected: str | None
    disturbance_params: dict[str, float] | None
    mpc_solve_s: list[float]
    pilot_step_s: list[float]
    fallbacks: dict[str, int]
    deadline_misses: int
    box_violation_steps: int
    max_box_excess: float
    states: np.ndarray  # (steps + 1, 4) true states
    commands: np.ndarray  # (steps, 2) applied commands
    observations: np.ndarray  # (steps, 4) what the Pilot saw
    records: list[StepRecord] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        d = self.scenario.disturbance
        return {
            "scenario": self.scenario.name,
            "model": self.model.value,
            "state_estimator": self.state_estimator,
            "observation_noise_std": self.scenario.noise_std,
            "seed": self.seed,
            "reached": self.reached,
            "failed": self.failed,
            "steps": self.steps,
            "cost": self.cost,
            "true_disturbance": d.kind.value,
            "true_params": d.as_dict(),
            "initial_state": list(self.scenario.initial_state),
            "disturbance_detected": self.disturbance_detected,
            "disturbance_params": self.disturbance_params,
            "model_error": self.model_error,
            "mpc_solve_us": percentiles_us(self.mpc_solve_s),
            "pilot_step_us": percentiles_us(self.pilot_step_s),
            "fallbacks": sum(self.fallbacks.values()),
            "fallback_reasons": dict(self.fallbacks),
            "deadline_misses": self.deadline_misses,
            "box_violation_steps": self.box_violation_steps,
            "max_box_excess": self.max_box_excess,
            "wall_s": self.wall_s,
        }


def _q32(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def run_episode(
    scenario: Scenario,
    config: PilotConfig,
    *,
    seed: int,
    burn_in_steps: int = 0,
    wire_float32: bool = False,
    keep_records: bool = False,
) -> EpisodeResult:
    """Run one episode; the seed's streams give noise and exploration (scenario already drawn).

    ``burn_in_steps`` > 0 is the authors' random-control warm-up: that many exploration steps
    from the initial state feed the estimators, then the vehicle is put back at its initial
    state and the counted episode starts (burn-in cost and steps are not counted).
    """
    streams = episode_streams(seed)
    vehicle = TruthVehicle(scenario, noise_rng=streams.noise)
    if burn_in_steps > 0:
        from dataclasses import replace

        config = config.replace(exploration=replace(config.exploration, steps=burn_in_steps))
    pilot = Pilot(config, rng=streams.exploration)
    quant = _q32 if wire_float32 else (lambda x: np.asarray(x, dtype=float))

    if burn_in_steps > 0:
        for _ in range(burn_in_steps):
            u, _rec = pilot.step(quant(vehicle.observe()))
            vehicle.step(quant(u))
        pilot.restart()
        vehicle.reset()

    t0 = time.perf_counter()
    states = [vehicle.state.copy()]
    commands: list[np.ndarray] = []
    observations: list[np.ndarray] = []
    records: list[StepRecord] = []
    mpc_solve_s: list[float] = []
    pilot_step_s: list[float] = []
    fallbacks: dict[str, int] = {}
    deadline_misses = 0
    cost = 0.0
    reached = failed = False
    box_steps = 0
    max_excess = 0.0
    for _n in range(scenario.max_steps):
        obs = quant(vehicle.observe())
        u, rec = pilot.step(obs)
        u = quant(u)
        pilot_step_s.append(rec.timing_s["total"])
        if rec.mpc is not None:
            mpc_solve_s.append(rec.mpc.solve_time_s)
            if rec.mpc.fallback_reason:
                fallbacks[rec.mpc.fallback_reason] = fallbacks.get(rec.mpc.fallback_reason, 0) + 1
        deadline_misses += int(rec.deadline_missed)
        if keep_records:
            records.append(rec)
        s_next = vehicle.step(u)
        cost += stage_cost(s_next, u)
        states.append(s_next)
        commands.append(np.asarray(u, dtype=float))
        observations.append(obs)
        excess = float(np.max(np.abs(s_next) - STATE_BOX))
        if excess > 0:
            box_steps += 1
            max_excess = max(max_excess, excess)
        dist = vehicle.distance_m
        if dist < scenario.reach_radius_m:
            reached = True
            break
        if dist >= scenario.fail_distance_m:
            failed = True
            break
    wall_s = time.perf_counter() - t0

    model_error = None
    if pilot.a is not None and config.model.estimates_transition:
        a_true, b_true = paper_matrices(scenario.dt_s, scenario.friction_per_s)
        model_error = float(np.sum((a_true - pilot.a) ** 2) + np.sum((b_true - pilot.b) ** 2))
    detected: str | None = None
    params: dict[str, float] | None = None
    if config.model.disturbance_estimator is not None:
        if pilot.disturbance is None:
            detected = DisturbanceKind.NONE.value
        else:
            detected = pilot.disturbance.kind.value
            params = dict(
                zip(PARAM_NAMES[pilot.disturbance.kind], pilot.disturbance.params, strict=True)
            )
    return EpisodeResult(
        scenario=scenario,
        model=config.model,
        state_estimator=config.state_estimator.value,
        seed=seed,
        reached=reached,
        failed=failed,
        steps=len(commands),
        cost=cost,
        wall_s=wall_s,
        model_error=model_error,
        disturbance_detected=detected,
        disturbance_params=params,
        mpc_solve_s=mpc_solve_s,
        pilot_step_s=pilot_step_s,
        fallbacks=fallbacks,
        deadline_misses=deadline_misses,
        box_violation_steps=box_steps,
        max_box_excess=max_excess,
        states=np.array(states),
        commands=np.array(commands).reshape(-1, 2),
        observations=np.array(observations).reshape(-1, 4),
        records=records,
    )

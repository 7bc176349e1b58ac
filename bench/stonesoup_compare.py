#!/usr/bin/env python3
"""Stone Soup on emtrack's scenes: the same seeded frames, the same bearing-strength model.

Reads the frames `emtrack sim --scenario clutter --frames FRAMES.jsonl` wrote (every candidate
of every frame, the truth, emtrack's confirmed tracks and its per-run GOSPA), runs Stone Soup
(PyPI `stonesoup`) on the candidates with

- the bearing-strength measurement in Stone Soup's own terms: elevation, bearing and
  sqrt(strength) = c / r from the sensor's position of the frame (`BearingStrength` below), or
  Stone Soup's `CartesianToElevationBearing` for a saturated candidate (no strength);
- the motion model of emtrack's filters as Stone Soup has it: a constant-velocity
  `CombinedLinearGaussianTransitionModel` with a random walk on c; the velocity's variance per
  step matched to emtrack's, the position's not quite (Stone Soup's continuous white
  acceleration gives sa^2 dt^4 / 3 where emtrack's piecewise constant one gives sa^2 dt^4 / 4);
- the trackers the issue names, tuned as Stone Soup's tutorials do: `GNNWith2DAssignment` over
  a Mahalanobis `DistanceHypothesiser`, or `JPDA` over a `PDAHypothesiser`; a
  `MultiMeasurementInitiator` (holding tracks associated by GNN, `min_points` 8 like emtrack's
  8 of 10) with an `UpdateTimeStepsDeleter` for holding tracks (3 steps) and for tracks (1 s);
- the first state of a track from one candidate as emtrack's filters start one: on the ray at
  the range prior (10 m, sigma 5 m), c = r sqrt(strength), velocity sigma 2 m/s;

and scores both with Stone Soup's `GOSPAMetric` (c, p as emtrack's, alpha = 2) against the
truth, frame by frame. Stone Soup's GOSPA of emtrack's own exported tracks is printed beside the
figure emtrack computed itself: an independent check of emtrack's metric.

    python3 bench/stonesoup_compare.py FRAMES.jsonl [--trackers gnn,jpda] [--json OUT]
"""

import argparse
import collections
import datetime
import json
import math
import sys
import time

import numpy as np
from scipy.stats import chi2
from stonesoup.base import Property
from stonesoup.dataassociator.neighbour import GNNWith2DAssignment
from stonesoup.dataassociator.probability import JPDA
from stonesoup.deleter.time import UpdateTimeStepsDeleter
from stonesoup.functions import cart2angles, gm_reduce_single
from stonesoup.hypothesiser.distance import DistanceHypothesiser
from stonesoup.hypothesiser.probability import PDAHypothesiser
from stonesoup.initiator.base import GaussianInitiator
from stonesoup.initiator.simple import MultiMeasurementInitiator
from stonesoup.measures import Mahalanobis
from stonesoup.metricgenerator.ospametric import GOSPAMetric
from stonesoup.models.measurement.nonlinear import (
    CartesianToElevationBearing,
    _AngleNonLinearGaussianMeasurement,
)
from stonesoup.models.transition.linear import (
    CombinedLinearGaussianTransitionModel,
    ConstantVelocity,
    RandomWalk,
)
from stonesoup.predictor.kalman import ExtendedKalmanPredictor
from stonesoup.types.angle import Bearing, Elevation
from stonesoup.types.array import StateVector, StateVectors
from stonesoup.types.detection import Detection
from stonesoup.types.hypothesis import SingleHypothesis
from stonesoup.types.state import GaussianState, State
from stonesoup.types.track import Track
from stonesoup.types.update import GaussianStateUpdate, Update
from stonesoup.updater.kalman import ExtendedKalmanUpdater

# The state: x, vx, y, vy, z, vz, c (Stone Soup's ordering of a constant-velocity model).
POSITION = (0, 2, 4)
POWER = 6
# emtrack's defaults for the scenes (emtrack_sim::scene_study::SceneStudyConfig::new and
# emtrack_core::tracker::TrackerConfig / InitConfig).
DT = 0.02
ACCEL_SIGMA = 0.1
POWER_SIGMA = 1e-4
RANGE_PRIOR = (10.0, 5.0)
VELOCITY_SIGMA = 2.0
GATE_PROBABILITY = 0.999
CONFIRM_POINTS = 8
CONFIRMED_COAST_STEPS = 50
HOLDING_COAST_STEPS = 3


class BearingStrength(_AngleNonLinearGaussianMeasurement):
    """Elevation, bearing and sqrt(strength) = c / r from `translation_offset`."""

    translation_offset: StateVector = Property(doc="Sensor position, x y z.")
    power_index: int = Property(default=POWER, doc="Index of c in the state.")

    @property
    def ndim_meas(self):
        return 3

    def _function(self, state, noise=False, **kwargs):
        if isinstance(noise, bool) or noise is None:
            noise = self.rvs(num_samples=state.state_vector.shape[1], **kwargs) if noise else 0
        xyz = state.state_vector[self.mapping, :] - self.translation_offset
        phi, theta = cart2angles(xyz[0, :], xyz[1, :], xyz[2, :])
        r = np.sqrt(np.sum(np.asarray(xyz, dtype=float) ** 2, axis=0))
        c = np.asarray(state.state_vector[self.power_index, :], dtype=float)
        return StateVectors([theta, phi, c / r]) + noise

    @staticmethod
    def _typed_vector():
        return np.array([[Elevation(0.0)], [Bearing(0.0)], [0.0]])


def detection(candidate, sensor, timestamp, sigmas):
    """A Stone Soup detection of one emtrack candidate, with its own measurement model."""
    bx, by, bz = candidate["bearing"]
    phi, theta = math.atan2(by, bx), math.asin(max(-1.0, min(1.0, bz)))
    sg, sn = sigmas
    # sigmas per tangent axis: elevation's is sg, bearing's sg / cos(elevation).
    sa = sg / max(math.cos(theta), 1e-3)
    offset = StateVector(sensor)
    strength = candidate["strength"]
    if strength is not None and strength > 0:
        model = BearingStrength(
            ndim_state=7, mapping=POSITION, noise_covar=np.diag([sg**2, sa**2, sn**2]),
            translation_offset=offset)
        vector = StateVector([Elevation(theta), Bearing(phi), math.sqrt(strength)])
    else:
        model = CartesianToElevationBearing(
            ndim_state=7, mapping=POSITION, noise_covar=np.diag([sg**2, sa**2]),
            translation_offset=offset)
        vector = StateVector([Elevation(theta), Bearing(phi)])
    d = Detection(vector, timestamp=timestamp, measurement_model=model)
    d.unit_bearing = np.array(candidate["bearing"], dtype=float)
    d.sensor = np.array(sensor, dtype=float)
    d.sqrt_strength = math.sqrt(strength) if strength else None
    return d


class RangePriorInitiator(GaussianInitiator):
    """A track from one candidate as emtrack starts one: on the ray at the range prior."""

    bearing_sigma: float = Property()
    sqrt_strength_sigma: float = Property()

    def initiate(self, detections, timestamp, **kwargs):
        tracks = set()
        r0, sr = RANGE_PRIOR
        for d in detections:
            g = d.unit_bearing
            x = np.zeros(7)
            x[list(POSITION)] = d.sensor + r0 * g
            p = np.zeros((7, 7))
            s = d.sqrt_strength
            if s is not None:
                c0 = r0 * s
                var_c = s * s * sr * sr + r0 * r0 * self.sqrt_strength_sigma**2
                cov_rc = s * sr * sr
            else:
                c0, var_c, cov_rc = 1.0, 1e4, 0.0
            x[POWER] = c0
            tangent = np.eye(3) - np.outer(g, g)
            pos = np.ix_(POSITION, POSITION)
            p[pos] = np.outer(g, g) * sr * sr + tangent * (r0 * self.bearing_sigma) ** 2
            p[list(POSITION), POWER] = g * cov_rc
            p[POWER, list(POSITION)] = g * cov_rc
            p[POWER, POWER] = var_c
            for v in (1, 3, 5):
                p[v, v] = VELOCITY_SIGMA**2
            tracks.add(Track([GaussianStateUpdate(
                StateVector(x), p, SingleHypothesis(None, d), timestamp=d.timestamp)]))
        return tracks


def transition_model():
    # emtrack: Q = sa^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] per step; Stone Soup's constant
    # velocity is a continuous white acceleration of PSD q: velocity variance q dt = sa^2 dt^2.
    q = ACCEL_SIGMA**2 * DT
    return CombinedLinearGaussianTransitionModel(
        [ConstantVelocity(q), ConstantVelocity(q), ConstantVelocity(q),
         RandomWalk(POWER_SIGMA**2 / DT)])


class Run:
    """One run's frames: the detections of every frame, its truth and emtrack's tracks."""

    def __init__(self):
        self.frames = []
        self.emtrack = None


def read_runs(path):
    runs = collections.defaultdict(Run)
    with open(path) as f:
        for line in f:
            record = json.loads(line)
            run = runs[record["run"]]
            if "emtrack" in record:
                run.emtrack = record["emtrack"]
            else:
                run.frames.append(record)
    return [runs[k] for k in sorted(runs)]


def stonesoup_tracker(kind, sigmas, clutter_density):
    predictor = ExtendedKalmanPredictor(transition_model())
    updater = ExtendedKalmanUpdater(measurement_model=None)
    gate = math.sqrt(chi2.ppf(GATE_PROBABILITY, 3))
    gnn = GNNWith2DAssignment(DistanceHypothesiser(
        predictor, updater, measure=Mahalanobis(), missed_distance=gate))
    if kind == "gnn":
        associator = gnn
    else:
        associator = JPDA(PDAHypothesiser(
            predictor, updater, clutter_spatial_density=clutter_density, prob_detect=0.9,
            prob_gate=GATE_PROBABILITY))
    initiator = MultiMeasurementInitiator(
        prior_state=GaussianState(np.zeros(7), np.eye(7)),
        deleter=UpdateTimeStepsDeleter(HOLDING_COAST_STEPS),
        data_associator=gnn, updater=updater, min_points=CONFIRM_POINTS,
        initiator=RangePriorInitiator(
            bearing_sigma=sigmas[0], sqrt_strength_sigma=sigmas[1]))
    deleter = UpdateTimeStepsDeleter(CONFIRMED_COAST_STEPS)
    return kind, associator, initiator, deleter, updater


def step(tracker, tracks, detections, timestamp):
    """One frame, as Stone Soup's `MultiTargetTracker` does it (with JPDA's mixture reduction
    from its JPDA tutorial)."""
    kind, associator, initiator, deleter, updater = tracker
    associations = associator.associate(tracks, detections, timestamp)
    used = set()
    for track, hypothesis in associations.items():
        if kind == "gnn":
            if hypothesis:
                track.append(updater.update(hypothesis))
                used.add(hypothesis.measurement)
            else:
                track.append(hypothesis.prediction)
            continue
        states, weights = [], []
        for h in hypothesis:
            if h:
                states.append(updater.update(h))
                used.add(h.measurement)
            else:
                states.append(h.prediction)
            weights.append(float(h.probability))
        mean, covar = gm_reduce_single(
            StateVectors([s.state_vector for s in states]),
            np.stack([s.covar for s in states], axis=2), np.asarray(weights))
        if any(h for h in hypothesis):
            track.append(GaussianStateUpdate(mean, covar, hypothesis, timestamp))
        else:
            track.append(GaussianState(mean, covar, timestamp=timestamp))
    tracks -= deleter.delete_tracks(tracks)
    tracks |= initiator.initiate(detections - used, timestamp)


def gospa_of(metric, positions, truth, timestamp):
    states = [State(StateVector(p), timestamp=timestamp) for p in positions]
    truths = [State(StateVector(t), timestamp=timestamp) for t in truth if t is not None]
    result, _ = metric.compute_gospa_metric(states, truths)
    return result.value


def run_stonesoup(run, kind, sigmas, clutter_density, metric):
    tracker = stonesoup_tracker(kind, sigmas, clutter_density)
    tracks = set()
    start = datetime.datetime(2026, 1, 1)
    sums = collections.Counter()
    elapsed = 0.0
    for f in run.frames:
        timestamp = start + datetime.timedelta(microseconds=f["stamp_ns"] / 1000)
        detections = {
            detection(c, f["sensor"], timestamp, sigmas)
            for c in f["candidates"] if not c["extended"]
        }
        t0 = time.perf_counter()
        step(tracker, tracks, detections, timestamp)
        elapsed += time.perf_counter() - t0
        positions = [
            [float(t.state_vector[i]) for i in POSITION] for t in tracks]
        for k, v in gospa_of(metric, positions, f["truth"], timestamp).items():
            sums[k] += v
    n = len(run.frames)
    return {k + "_mean": v / n for k, v in sums.items()}, elapsed / n


def emtrack_by_stonesoup_metric(run, metric):
    """Stone Soup's GOSPA of emtrack's own confirmed tracks, frame by frame."""
    sums = collections.Counter()
    start = datetime.datetime(2026, 1, 1)
    for f in run.frames:
        timestamp = start + datetime.timedelta(microseconds=f["stamp_ns"] / 1000)
        positions = [t[1:] for t in f["tracks"]]
        for k, v in gospa_of(metric, positions, f["truth"], timestamp).items():
            sums[k] += v
    return {k + "_mean": v / len(run.frames) for k, v in sums.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("frames")
    parser.add_argument("--trackers", default="gnn,jpda")
    parser.add_argument("--c", type=float, default=2.0)
    parser.add_argument("--p", type=float, default=1.0)
    parser.add_argument("--bearing-sigma", type=float, default=0.002)
    parser.add_argument("--sqrt-strength-sigma", type=float, default=0.005)
    parser.add_argument(
        "--clutter-density", type=float, default=10.0,
        help="JPDA's clutter per unit of (elevation rad x bearing rad x sqrt strength)")
    parser.add_argument("--max-frames", type=int, help="only each run's first frames")
    parser.add_argument("--json")
    args = parser.parse_args()
    runs = read_runs(args.frames)
    if args.max_frames:
        for r in runs:
            r.frames = r.frames[: args.max_frames]
    if not runs:
        sys.exit(f"{args.frames}: no frames")
    metric = GOSPAMetric(c=args.c, p=args.p)
    sigmas = (args.bearing_sigma, args.sqrt_strength_sigma)
    out = {"runs": len(runs), "frames_per_run": len(runs[0].frames), "c": args.c, "p": args.p,
           "candidates_per_frame": float(np.mean(
               [len(f["candidates"]) for r in runs for f in r.frames])),
           "emtrack": {}, "emtrack_by_stonesoup_metric": {}, "stonesoup": {}}

    def mean_of(dicts):
        return {k: float(np.mean([d[k] for d in dicts])) for k in dicts[0]}

    # emtrack's own figure is of whole runs: beside Stone Soup's metric only when no frame was cut.
    out["emtrack"] = None if args.max_frames else mean_of([r.emtrack for r in runs])
    out["emtrack_by_stonesoup_metric"] = mean_of([emtrack_by_stonesoup_metric(r, metric) for r in runs])
    for kind in filter(None, args.trackers.split(",")):
        figures, times = [], []
        for r in runs:
            f, t = run_stonesoup(r, kind, sigmas, args.clutter_density, metric)
            figures.append(f)
            times.append(t)
        out["stonesoup"][kind] = {**mean_of(figures), "ms_per_frame": 1e3 * float(np.median(times))}
        print(f"stonesoup {kind}: GOSPA {out['stonesoup'][kind]['distance_mean']:.3f} m, "
              f"{out['stonesoup'][kind]['ms_per_frame']:.1f} ms a frame", flush=True)
    print(f"emtrack on these frames (Stone Soup's GOSPAMetric of its tracks): GOSPA "
          f"{out['emtrack_by_stonesoup_metric']['distance_mean']:.3f} m")
    if not args.max_frames:
        print(f"emtrack's own GOSPA of the same runs: {out['emtrack']['gospa_mean']:.3f} m")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()

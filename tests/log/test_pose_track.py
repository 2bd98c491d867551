"""companion.log.schemas.messages.PoseTrack: the display track stays bounded on long runs."""

from __future__ import annotations

from companion.log.schemas.messages import PoseTrack


def _trajectories(track: PoseTrack, steps: int) -> list[dict]:
    out = []
    for n in range(steps):
        for topic, _t, payload in track.messages(n, n * 100_000_000, (0.01 * n, 0.0, 0.1, 0.0)):
            if topic == "/trajectory":
                out.append(payload)
    return out


def test_a_long_run_keeps_a_bounded_evenly_spaced_track_ending_at_the_vehicle():
    track = PoseTrack(child_frame_id="base", pose_topic="/pose", trajectory_topic="/trajectory")
    trajectories = _trajectories(track, 20_000)
    assert len(track.poses) <= 2 * track.max_poses  # not one pose a step for ever
    last = trajectories[-1]["poses"]
    assert 0 < len(last) <= track.max_poses
    xs = [p["position"]["x"] for p in last]
    assert xs[0] == 0.0 and abs(xs[-1] - 0.01 * 19_990) < 1e-9  # from the start to now
    gaps = sorted(round(b - a, 6) for a, b in zip(xs, xs[1:], strict=False))
    assert gaps[-1] <= 2 * gaps[len(gaps) // 2] + 1e-9  # evenly thinned: no hole


def test_a_short_run_shows_every_pose():
    track = PoseTrack(child_frame_id="base", pose_topic="/pose", trajectory_topic="/trajectory")
    last = _trajectories(track, 401)[-1]["poses"]
    assert len(last) == 401

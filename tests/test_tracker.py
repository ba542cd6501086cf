"""``PoseTracker`` on a short rendered sequence (a camera circling a table): track ids stay
stable, poses follow the ground truth, an object hidden for a few frames keeps its id, a track
turned wrong is corrected by the fresh hypothesis, the segmenter-free frames follow objects by
their own masks, the category is filtered over the track; typed errors and the removed
parameters' messages; ``predict --frames --track``; the tracking benchmark's metrics;
``motion: scene`` (the camera from the objects): a turn the registration cannot see, a moved
object, one object alone."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from priorpose import CameraIntrinsics, Detection, PoseEstimator, PoseTracker, TrackerConfig
from priorpose.core.symmetry import is_y_symmetric
from priorpose.errors import ConfigError, InvalidInputError, TrackingError
from priorpose.eval.tracking import ObjectFrame, _summarise, compare_tracking, worst_sequence
from priorpose.geometry import geodesic_angle_deg, y_axis_angle_deg
from priorpose.synth import DepthNoise, orbit_camera_path, render_sequence, sample_scene
from priorpose.tracking import REMOVED_PARAMETERS, fuse

# a 320x240 CAMERA25-like camera: 4x cheaper, the objects still 2500-18000 pixels
CAM = CameraIntrinsics(288.75, 288.75, 159.5, 119.5, 320, 240)
N_FRAMES = 6


@pytest.fixture(scope="module")
def frames():
    # a bottle, a camera and a bowl; the camera turns 2 deg per frame about the table
    scene = sample_scene(8, CAM, split="test", n_objects=3, n_distractors=0)
    return render_sequence(scene, orbit_camera_path(scene, N_FRAMES, step_deg=2.0),
                           DepthNoise(), nthreads=1)


@pytest.fixture(scope="module")
def estimator():
    # a named model, not the default: each case puts a track in a given state, and another
    # model's poses would start it elsewhere
    return PoseEstimator.from_config("default", model="priorpose.cpu-small-v10")


def _gt_dets(rendered):
    """Ground-truth detections with categories, and the object id of each."""
    objs = [o for o in rendered.objects if not o.is_distractor and o.n_pixels >= 150]
    return ([Detection(rendered.instance_mask == o.instance_id, o.category) for o in objs],
            [o.instance_id for o in objs])


def _errors(rendered, oid: int, pose) -> tuple[float, float]:
    g = rendered.objects[oid - 1]
    sym = is_y_symmetric(g.category, int(g.handle_visible))
    rot = (y_axis_angle_deg if sym else geodesic_angle_deg)(g.rotation, pose.rotation)
    return rot, 100 * float(np.linalg.norm(pose.translation - g.translation))


def _owner(rendered, mask) -> int:
    """The object id covering most of ``mask``."""
    return int(np.argmax(np.bincount(rendered.instance_mask[mask], minlength=256)))


def test_track_ids_are_stable_and_poses_follow_the_ground_truth(frames, estimator):
    tracker = PoseTracker(estimator)
    ids: dict[int, set[int]] = {}
    first: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    modes, rots, seen = [], [], []
    for f, rendered in enumerate(frames):
        dets, oids = _gt_dets(rendered)
        out = tracker.update(rendered.frame, dets)
        assert len(out) == len(dets) == 3
        for obj in out:
            seen.append((f, obj))
            oid = oids[obj.detection]
            ids.setdefault(oid, set()).add(obj.track_id)
            assert obj.pose.extras["track"]["id"] == obj.track_id
            rot, trans = _errors(rendered, oid, obj.pose)
            # one frame of the camera reaches 9° (the mean over the sequence is ~1.5°)
            assert rot < 10.0 and trans < 2.0, (f, oid, obj.mode, rot, trans)
            rots.append(rot)
            g = rendered.objects[oid - 1]
            if f == 0:
                assert obj.mode == "new"
                first[oid] = (obj.pose.translation, g.translation)
            else:
                modes.append(obj.mode)
            if f == N_FRAMES - 1:  # the estimate moved as the object moved in the camera
                (t0, g0), t1, g1 = first[oid], obj.pose.translation, g.translation
                assert np.linalg.norm((t1 - t0) - (g1 - g0)) < 0.015
    assert np.mean(rots) < 2.5, rots
    assert all(len(s) == 1 for s in ids.values())  # one track per object ...
    assert len(set.union(*ids.values())) == 3      # ... and one object per track
    assert set.union(*ids.values()) == {0, 1, 2}
    # the prediction won (alone or fused with the fresh hypothesis) on (nearly) every frame
    assert all(m in ("tracked", "fresh", "redetected") for m in modes)
    assert modes.count("tracked") >= 0.8 * len(modes)
    assert set(tracker.timings_ms) == {"segment", "track", "estimate", "total"}
    assert not any(tr.segmented for tr in tracker.tracks)  # the caller's detections
    # a fresh hypothesis on every fourth frame of each track (fresh_every: 4): frame 4
    fresh = [(f, o.pose.extras["track"]["fresh"]) for f, o in seen]
    assert {f for f, info in fresh if info is not None} == {4}
    assert all(info["agreed"] for _, info in fresh if info is not None)
    # the size is the track's mean over its observations (first estimate, measurements, the
    # fresh hypothesis of frame 4)
    for tr in tracker.tracks:
        assert 2 <= tr.size_count <= N_FRAMES + 1
        np.testing.assert_allclose(tr.pose.size, tr.size)


@pytest.mark.parametrize("max_missed", [3, 1])
def test_a_lost_object_is_redetected_under_its_id_or_dropped(frames, estimator, max_missed):
    tracker = PoseTracker(estimator, max_missed=max_missed)
    lost_oid = 2  # the camera
    track_of = {}
    for f, rendered in enumerate(frames[:5]):
        dets, oids = _gt_dets(rendered)
        if f in (2, 3):  # hidden for two frames
            keep = [k for k, o in enumerate(oids) if o != lost_oid]
            dets, oids = [dets[k] for k in keep], [oids[k] for k in keep]
        out = tracker.update(rendered.frame, dets)
        by_oid = {oids[o.detection]: o for o in out}
        if f < 2:
            track_of[f] = by_oid[lost_oid].track_id
        elif f in (2, 3):
            assert lost_oid not in by_oid
            alive = [tr.id for tr in tracker.tracks]
            assert (track_of[0] in alive) == (max_missed > f - 1)
        else:
            back = by_oid[lost_oid]
            rot, trans = _errors(rendered, lost_oid, back.pose)
            assert rot < 8.0 and trans < 2.0
            if max_missed == 3:  # found again: the full estimator, under its old id
                assert back.mode == "redetected" and back.track_id == track_of[0]
                re = back.pose.extras["track"]["reestimate"]
                assert re["reason"] == "lost" and re["tracked_score"] is None
                assert re["fresh_score"] == back.pose.extras["track"]["fit_score"]
            else:  # dropped after one miss: a new track with a new id
                assert back.mode == "new" and back.track_id == 3
    assert track_of[0] == track_of[1]


def _turn_track(tracker, category: str, deg: float):
    """Turn the track of ``category`` by ``deg`` about its up axis (a track gone wrong, or a
    near-symmetric body whose turn the registration did not follow); returns the track."""
    tr = next(t for t in tracker.tracks if t.category == category)
    turn = Rotation.from_rotvec(tr.pose.rotation[:, 1] * np.radians(deg)).as_matrix()
    tr.pose = tr.pose.replace(rotation=turn @ tr.pose.rotation)
    tr.previous = None
    return tr


@pytest.fixture(scope="module")
def mug_frames():
    """A mug with its handle in view among bowls and a can (val scene 8), the camera circling
    the table by 3° per frame."""
    from priorpose.eval.tracking import render_benchmark_sequences

    seq = render_benchmark_sequences(1, 5, 8, CAM, step_deg=3.0, split="val", nthreads=1)[0]
    mug = next(o.instance_id for o in seq[0].objects if o.category == "mug")
    assert seq[0].objects[mug - 1].handle_visible
    return seq, mug


@pytest.mark.parametrize("case", ["camera 120", "mug 35"])
def test_a_track_turned_wrong_is_corrected_by_the_fresh_hypothesis(frames, mug_frames,
                                                                   estimator, case):
    """A track turned about its up axis after frame 0 (120°: gone wrong; 35° of a mug: the
    drift of a near-symmetric body whose turn the registration does not see) is right again
    within two frames with a fresh hypothesis every second frame: the fresh hypothesis of
    frame 2 disagrees with it and wins on the shape score (``fresh``), or the score fell and
    the full estimator took over."""
    category, deg = case.split()
    seq, oid = (frames, 2) if category == "camera" else mug_frames
    tracker = PoseTracker(estimator, fresh_every=2)
    errors, modes, infos = [], [], []
    for f, rendered in enumerate(seq[:4]):
        dets, oids = _gt_dets(rendered)
        out = tracker.update(rendered.frame, dets)
        obj = next(o for o in out if oids[o.detection] == oid)
        errors.append(_errors(rendered, oid, obj.pose))
        modes.append(obj.mode)
        infos.append(obj.pose.extras["track"])
        if f == 0:
            _turn_track(tracker, category, float(deg))
    assert all(rot < 8.0 and trans < 2.0 for rot, trans in errors[2:]), (errors, modes)
    f = next(f for f in (1, 2) if modes[f] in ("fresh", "redetected"))
    if modes[f] == "fresh":  # the two disagreed and the fresh one scored higher
        fresh = infos[f]["fresh"]
        assert f == 2 and not fresh["agreed"] and fresh["rotation_deg"] > 15.0
        assert fresh["fresh_score"] > fresh["tracked_score"]
    else:  # the turned pose scored too low: the full estimator took over
        assert infos[f]["reestimate"]["reason"] == "score"
    # without fresh hypotheses (fresh_every beyond the sequence) nothing corrects the mug
    if category == "mug":
        tracker = PoseTracker(estimator, fresh_every=100)
        for f, rendered in enumerate(seq[:4]):
            dets, oids = _gt_dets(rendered)
            out = tracker.update(rendered.frame, dets)
            if f == 0:
                _turn_track(tracker, category, float(deg))
        obj = next(o for o in out if oids[o.detection] == oid)
        assert _errors(seq[3], oid, obj.pose)[0] > 15.0


def test_without_detections_objects_follow_their_own_masks(frames, estimator):
    tracker = PoseTracker(estimator, detect_every=3)
    track_of: dict[int, set[int]] = {}
    for f, rendered in enumerate(frames):
        out = tracker.update(rendered.frame)
        segmented = tracker.timings_ms["segment"] > 0
        assert segmented == (f % 3 == 0)
        found = {}
        for obj in out:
            assert obj.track_id is not None
            assert (obj.detection is None) == (not segmented)
            oid = _owner(rendered, obj.mask)
            assert oid not in found  # one track per object
            found[oid] = obj
            track_of.setdefault(oid, set()).add(obj.track_id)
            if not segmented:
                assert obj.mode == "tracked"
                # the own mask is the object: most of it lies on the object
                assert (rendered.instance_mask[obj.mask] == oid).mean() > 0.9
            rot, trans = _errors(rendered, oid, obj.pose)
            assert trans < 3.0, (f, oid, trans)
        assert set(found) == {1, 2, 3}
    assert all(len(s) == 1 for s in track_of.values())
    assert all(tr.segmented for tr in tracker.tracks)


def test_the_category_is_filtered_over_the_track(frames, estimator):
    """Tracks of the segmenter's masks sum the classifier's scores of each label over their
    frames; on the next segmentation a track whose wrong label has a low sum (set here: the
    bowl labelled a mug at 0.05) takes what the classifier now says once its sum is higher,
    is re-estimated as it (reason ``category``) and right; one whose wrong label has a sum no
    single later label beats (the camera labelled a mug at 1.01) keeps it for now."""
    tracker = PoseTracker(estimator, detect_every=1)
    out = tracker.update(frames[0].frame)
    by_oid = {_owner(frames[0], o.mask): tr for o in out for tr in tracker.tracks
              if tr.id == o.track_id}
    assert all(len(tr.category_scores) == 1 and 0 < tr.category_scores[tr.category] <= 1
               for tr in tracker.tracks)
    bowl, camera = by_oid[3], by_oid[2]
    assert (bowl.category, camera.category) == ("bowl", "camera")
    bowl.category, bowl.category_scores = "mug", {"mug": 0.05}
    camera.category, camera.category_scores = "mug", {"mug": 1.01}
    out = tracker.update(frames[1].frame)
    got = {o.track_id: o for o in out}
    obj = got[bowl.id]
    assert obj.mode == "redetected" and obj.pose.category == bowl.category == "bowl"
    assert obj.pose.extras["track"]["reestimate"]["reason"] == "category"
    rot, trans = _errors(frames[1], _owner(frames[1], obj.mask), obj.pose)
    assert rot < 8.0 and trans < 2.0
    assert set(bowl.category_scores) == {"mug", "bowl"}
    assert got[camera.id].pose.category == camera.category == "mug"
    assert camera.category_scores["camera"] < 1.01
    with pytest.raises(InvalidInputError, match="observations"):
        estimator.classify(frames[0].frame, _gt_dets(frames[0])[0], [])


def _footless(rendered, oid: int) -> tuple[list[Detection], list[int]]:
    """Ground-truth detections with the lower 45 % of object ``oid``'s mask rows removed: its
    foot hidden (as behind another object), so no plane is found touching it."""
    dets, ids = _gt_dets(rendered)
    out = []
    for det, i in zip(dets, ids):
        mask = det.mask
        if i == oid:
            rows = np.nonzero(mask.any(axis=1))[0]
            mask = mask.copy()
            mask[rows[0] + int(0.55 * (rows[-1] - rows[0])):] = False
        out.append(Detection(mask, det.category))
    return out, ids


def test_a_track_without_its_own_table_takes_its_neighbours(frames, estimator):
    """The camera (object 2) seen without its foot gets no table of its own (the search
    wants the object's lowest points on the plane); tracked, it takes the table of the
    nearest track that has one, refitted with the others' (one table), and stays upright."""
    tracker = PoseTracker(estimator)
    tilts, planes = [], []
    for f, rendered in enumerate(frames):
        dets, ids = _footless(rendered, 2)
        out = {o.detection: o for o in tracker.update(rendered.frame, dets)}
        obj = out[ids.index(2)]
        up_gt = rendered.objects[1].rotation[:, 1]
        tilts.append(float(np.degrees(np.arccos(np.clip(obj.pose.rotation[:, 1] @ up_gt,
                                                        -1.0, 1.0)))))
        planes.append(bool(obj.pose.extras["refine"]["support_plane"]))
        if f == 0:
            assert obj.mode == "new" and not planes[0]  # no table touching it
        else:
            assert obj.mode == "tracked"
    assert all(planes[1:]) and max(tilts[1:]) < 0.5, (planes, tilts)


def test_bad_input_and_config_raise_typed_errors(frames, estimator):
    with pytest.raises(ConfigError, match=r"unknown tracker config key\(s\) \['detect_evry'\]"
                                          r".*detect_every"):
        PoseTracker(estimator, {"detect_evry": 2})
    with pytest.raises(ConfigError, match="detect_every must be an integer >= 1"):
        TrackerConfig(detect_every=0)
    with pytest.raises(ConfigError, match="fresh_every must be an integer >= 1"):
        TrackerConfig(fresh_every=0)
    with pytest.raises(ConfigError, match=r"motion 'kalman' is not valid. Valid: \["):
        PoseTracker(estimator, motion="kalman")
    with pytest.raises(ConfigError, match="constant_velocity was removed"):
        TrackerConfig(motion="constant_velocity")
    with pytest.raises(ConfigError, match="fresh_weight must be in"):
        TrackerConfig(fresh_weight=1.5)
    assert len([f for f in TrackerConfig.__dataclass_fields__]) <= 10
    # the tracker's registration: one start, the foot pinned to the table
    cfg = PoseTracker(estimator).refiner.config
    assert cfg.floor_pin and cfg.n_local == 1 and cfg.measure_revolution_height
    with pytest.raises(InvalidInputError, match="needs a PoseEstimator"):
        PoseTracker("default")  # type: ignore[arg-type]
    tracker = PoseTracker(estimator)
    with pytest.raises(InvalidInputError, match="frame must be an RGBDFrame"):
        tracker.update(np.zeros((240, 320)))  # type: ignore[arg-type]
    frame = frames[0].frame
    with pytest.raises(InvalidInputError, match=r"detections\[0\].mask is \(10, 10\)"):
        tracker.update(frame, [Detection(np.ones((10, 10), bool), "mug")])
    with pytest.raises(InvalidInputError, match="one Detection"):
        tracker.update(frame, Detection(frames[0].instance_mask == 1, "mug"))  # type: ignore
    tracker.update(frame, [])
    other = type(frame)(frame.color, frame.depth, CameraIntrinsics(300.0, 300.0, 159.5, 119.5,
                                                                  320, 240))
    with pytest.raises(TrackingError, match=r"reset\(\)"):
        tracker.update(other, [])
    tracker.reset()
    assert tracker.update(other, []) == []
    no_seg = PoseEstimator(estimator.config, estimator.backend, estimator.priors,
                           refiner=estimator.refiner)
    with pytest.raises(InvalidInputError, match="no segmenter"):
        PoseTracker(no_seg).update(frame)


@pytest.mark.parametrize("name", sorted(REMOVED_PARAMETERS))
def test_a_removed_parameter_names_its_successor(estimator, name):
    """Each parameter of the earlier tracker gets an error that says what replaced it, from
    every place a tracker config is read."""
    successor = REMOVED_PARAMETERS[name]
    for make in (lambda: TrackerConfig.from_dict({name: 1}),
                 lambda: PoseTracker(estimator, **{name: 1})):
        with pytest.raises(ConfigError) as err:
            make()
        assert f"{name!r} was removed (replaced by {successor})" in str(err.value)
        assert "fresh_weight" in str(err.value)  # the valid ones are listed


def test_fuse_moves_the_prediction_toward_the_fresh_hypothesis():
    turn = Rotation.from_rotvec([0.0, 0.0, np.radians(20.0)]).as_matrix()
    R, t = fuse(np.eye(3), np.zeros(3), turn, np.array([0.1, 0.0, 0.0]), 0.25)
    assert geodesic_angle_deg(R, np.eye(3)) == pytest.approx(5.0)
    np.testing.assert_allclose(t, [0.025, 0.0, 0.0])
    # symmetric about y: a turn about y is no difference; only the axis moves
    about_y = Rotation.from_rotvec([0.0, np.radians(90.0), 0.0]).as_matrix()
    tilt = Rotation.from_rotvec([np.radians(8.0), 0.0, 0.0]).as_matrix()
    R, _ = fuse(np.eye(3), np.zeros(3), tilt @ about_y, np.zeros(3), 0.5, symmetric=True)
    assert y_axis_angle_deg(R, np.eye(3)) == pytest.approx(4.0, abs=1e-6)
    assert geodesic_angle_deg(R, np.eye(3)) == pytest.approx(4.0, abs=1e-6)


def test_predict_frames_track_writes_track_ids(frames, tmp_path, capsys):
    from priorpose.cli import main
    from priorpose.data.nocs_format import write_frame

    seq = tmp_path / "seq"
    for f, rendered in enumerate(frames[:3]):
        write_frame(seq, f"{f:04d}", rendered)
    out = tmp_path / "out"
    rc = main(["predict", "--frames", str(seq), "--track", "--detect-every", "2",
               "--out", str(out)])
    assert rc == 0
    recs = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert [r["frame"] for r in recs] == [0, 1, 2]
    assert recs[0]["tracker"]["detect_every"] == 2
    ids = [sorted(o["track_id"] for o in r["objects"] if o["track_id"] is not None)
           for r in recs]
    assert ids[0] == ids[1] == ids[2] and len(ids[0]) == 3
    assert [o["track_mode"] for o in recs[0]["objects"]] == ["new"] * 3
    assert all(o["detection"] is None and o["track_mode"] == "tracked"
               for o in recs[1]["objects"])  # no segmentation on frame 1
    assert recs[1]["timings_ms"]["segment"] == 0.0 and recs[2]["timings_ms"]["segment"] > 0
    assert all(o["extras"]["track"]["id"] == o["track_id"] for r in recs for o in r["objects"])
    # the nested re-estimate record is written too (None, or why and the two scores)
    assert all("reestimate" in o["extras"]["track"] for r in recs for o in r["objects"])
    assert "tracks 0,1,2" in capsys.readouterr().out
    assert main(["predict", "--color", "c.png", "--depth", "d.png", "--track"]) == 1
    assert "--track and --detect-every follow the objects of a sequence" in \
        capsys.readouterr().err


def test_compare_tracking_runs_both_methods_on_the_same_frames(frames, estimator):
    res = compare_tracking(estimator, [frames[:3]], masks="gt", min_pixels=150, warmup=False)
    for m in ("independent", "tracking"):
        s = res["summary"][m]
        assert s["object_frames"] == 9 and s["coverage"] == 1.0 and s["compared"] == 9
        assert s["translation_cm"] < 2.0 and s["ms_per_frame"] > 0
    assert res["summary"]["tracking"]["track_ids"] == 3
    assert res["summary"]["tracking"]["new"] == 3 and res["summary"]["tracking"]["tracked"] >= 5


def _record(method, f, R, t, R_gt, t_gt, symmetric=False):
    return ObjectFrame(method, 0, f, 1, "camera", symmetric, R_gt, t_gt, R, t)


def test_jitter_is_the_change_of_the_error_not_of_the_pose():
    """A pose with a constant offset from a moving ground truth has zero jitter; one whose
    error flips between +a and -a has jitter 2a; errors are measured where both have poses."""
    recs, a = [], 3.0
    off = Rotation.from_rotvec([0, np.radians(4.5), 0]).as_matrix()  # inside 5°, off the edge
    for f in range(4):
        R_gt = Rotation.from_rotvec([0, 0, np.radians(4 * f)]).as_matrix()
        t_gt = np.array([0.01 * f, 0, 0.6])
        recs.append(_record("independent", f, off @ R_gt, t_gt + [0, 0.01, 0], R_gt, t_gt))
        flip = Rotation.from_rotvec([np.radians(a * (-1) ** f), 0, 0]).as_matrix()
        recs.append(_record("tracking", f, flip @ R_gt, t_gt + [0.002 * (-1) ** f, 0, 0],
                            R_gt, t_gt))
    times = {"independent": [(0, f, 10.0) for f in range(4)],
             "tracking": [(0, f, 4.0 if f else 10.0) for f in range(4)]}
    s = _summarise(recs, times)
    assert s["independent"]["jitter_rotation_deg"] == pytest.approx(0.0, abs=1e-6)
    assert s["independent"]["jitter_translation_cm"] == pytest.approx(0.0, abs=1e-9)
    assert s["independent"]["rotation_deg"] == pytest.approx(4.5)
    assert s["independent"]["translation_cm"] == pytest.approx(1.0)
    assert s["tracking"]["jitter_rotation_deg"] == pytest.approx(2 * a)
    assert s["tracking"]["jitter_translation_cm"] == pytest.approx(0.4)
    assert s["tracking"]["ms_per_frame"] == pytest.approx(5.5)
    assert s["tracking"]["ms_per_frame_after_first"] == pytest.approx(4.0)
    assert s["tracking"]["5deg2cm"] == 1.0 and s["independent"]["5deg2cm"] == 1.0


def test_bench_tracking_writes_both_methods(tmp_path, capsys):
    from priorpose.cli import main

    cam = tmp_path / "cam.json"
    CAM.save(cam)
    out, rec = tmp_path / "bench.json", tmp_path / "records.jsonl"
    rc = main(["bench", "tracking", "--sequences", "1", "--frames", "2", "--intrinsics",
               str(cam), "--min-pixels", "150", "--masks", "gt", "--out", str(out),
               "--seed", "4", "--records", str(rec)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["frames"] == 2 and res["intrinsics"]["width"] == 320
    summary = res["results"]["gt"]["summary"]
    assert set(summary) == {"independent", "tracking"}
    assert summary["tracking"]["object_frames"] == summary["independent"]["object_frames"] > 0
    # the records: one per object-frame and method, whose errors give the summary's means
    rows = [json.loads(line) for line in rec.read_text().splitlines()]
    n = int(summary["tracking"]["object_frames"])
    assert len(rows) == 2 * n and {r["masks"] for r in rows} == {"gt"}
    assert {r["scene_seed"] for r in rows} == {4} and {r["frame"] for r in rows} == {0, 1}
    by = {(r["method"], r["frame"], r["object_id"]): r for r in rows}
    both = [k for k in by if k[0] == "tracking" and by[k]["rotation_deg"] is not None
            and by[("independent",) + k[1:]]["rotation_deg"] is not None]
    for method in ("independent", "tracking"):
        mean = np.mean([by[(method,) + k[1:]]["rotation_deg"] for k in both])
        assert mean == pytest.approx(summary[method]["rotation_deg"])
    assert {by[k]["mode"] for k in both} <= {"new", "tracked", "fresh", "redetected"}
    assert all(by[k]["track_id"] is not None for k in both)
    (seq,) = res["results"]["gt"]["per_sequence"]
    assert (seq["scene_seed"], seq["orbit"]) == (4, 0) and res["results"]["gt"]["worst_sequence"] == 0
    assert summary["tracking"]["id_switches"] == 0
    printed = capsys.readouterr().out
    assert "tracking is" in printed and "worst sequence: scene 4 orbit 0" in printed
    assert main(["bench", "tracking", "--masks", "sam", "--out", str(out)]) == 1
    assert "valid sources are ['gt', 'segmenter']" in capsys.readouterr().err



def test_id_switches_and_the_worst_sequence_are_counted():
    """An object whose track id changes (0, 0, gap, 1, 1, 2) has two switches; the worst
    sequence is the one where tracking loses most 5°2cm, then rotation."""
    from priorpose.eval.tracking import _id_switches

    I = np.eye(3)
    recs = [ObjectFrame("tracking", 0, f, 1, "mug", False, I, np.zeros(3), I, np.zeros(3),
                        track_id=tid) for f, tid in [(0, 0), (1, 0), (3, 1), (4, 1), (5, 2)]]
    recs.append(ObjectFrame("tracking", 0, 0, 2, "can", True, I, np.zeros(3), I, np.zeros(3),
                            track_id=5))
    assert _id_switches(recs) == 2
    seq = [{"independent": {"5deg2cm": 0.9, "rotation_deg": 2.0},
            "tracking": {"5deg2cm": 0.9, "rotation_deg": 3.0}},
           {"independent": {"5deg2cm": 0.8, "rotation_deg": 2.0},
            "tracking": {"5deg2cm": 0.7, "rotation_deg": 1.0}},
           {"independent": {"5deg2cm": 0.8, "rotation_deg": 2.0},
            "tracking": {"5deg2cm": 0.8, "rotation_deg": 2.5}}]
    assert worst_sequence(seq) == 1 and worst_sequence(seq[::2]) == 0
    assert worst_sequence([]) is None


def test_benchmark_orbits_are_other_paths_round_the_same_scene():
    from priorpose.eval.tracking import render_benchmark_sequences, sequence_labels

    seqs = render_benchmark_sequences(1, 2, seed=4, intrinsics=CAM, orbits=2, noise=False)
    assert sequence_labels(4, 1, 2) == [(4, 0), (4, 1)]
    a, b = seqs[0][0].scene, seqs[1][0].scene
    assert [o.category for o in a.objects] == [o.category for o in b.objects]
    # the second orbit starts half way round: the camera is on the other side of the table
    ca, cb = a.T_world_from_cam[:3, 3], b.T_world_from_cam[:3, 3]
    assert np.linalg.norm(ca - cb) > 0.3
    with pytest.raises(InvalidInputError, match="orbits"):
        render_benchmark_sequences(1, 1, seed=4, intrinsics=CAM, orbits=0)


def test_bench_tracking_with_a_depth_sensor(tmp_path, capsys):
    from priorpose.cli import main
    from priorpose.eval.tracking import render_benchmark_sequences
    from priorpose.synth.sensors import build_sensor

    cam = tmp_path / "cam.json"
    CAM.save(cam)
    out = tmp_path / "bench.json"
    rc = main(["bench", "tracking", "--sequences", "1", "--frames", "1", "--intrinsics",
               str(cam), "--min-pixels", "150", "--masks", "gt", "--out", str(out),
               "--seed", "4", "--sensor", "active-stereo", "--sensor-set", "preset=d415"])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["sensor"]["name"] == "active-stereo:d415" and res["sensor"]["ir_width"] == 1280
    assert res["results"]["gt"]["summary"]["tracking"]["object_frames"] > 0
    # the sequences it rendered: the sensor's depth, not the SynthNOCS noise
    sensor = build_sensor("active-stereo", {"preset": "d415"})
    (seq,) = render_benchmark_sequences(1, 1, seed=4, intrinsics=CAM, sensor=sensor)
    (noisy,) = render_benchmark_sequences(1, 1, seed=4, intrinsics=CAM)
    assert not np.array_equal(seq[0].frame.depth, noisy[0].frame.depth)
    np.testing.assert_array_equal(seq[0].frame.color, noisy[0].frame.color)
    capsys.readouterr()
    assert main(["bench", "tracking", "--sensor-set", "preset=d415", "--out", str(out)]) == 1
    assert "--sensor-set needs --sensor" in capsys.readouterr().err


# -- motion: scene ----------------------------------------------------------------------------


def _motion_error(rendered, before, T_now_from_before) -> tuple[float, float]:
    """``(°, cm)``: an estimated frame-to-frame camera motion against the ground truth's."""
    truth = np.linalg.inv(rendered.scene.T_world_from_cam) @ before.scene.T_world_from_cam
    return (geodesic_angle_deg(T_now_from_before[:3, :3], truth[:3, :3]),
            100 * float(np.linalg.norm(T_now_from_before[:3, 3] - truth[:3, 3])))


def _camera_error(rendered, first, T_cam_from_world) -> tuple[float, float]:
    """``(°, cm)``: an estimated ``T_cam_from_world`` (world: the camera of frame ``first``)
    against the ground-truth motion of the camera since."""
    truth = np.linalg.inv(rendered.scene.T_world_from_cam) @ first.scene.T_world_from_cam
    return (geodesic_angle_deg(T_cam_from_world[:3, :3], truth[:3, :3]),
            100 * float(np.linalg.norm(T_cam_from_world[:3, 3] - truth[:3, 3])))


def test_scene_motion_follows_the_turn_the_registration_cannot_see(estimator):
    """A mug with its handle in view among bowls and a can (val scene 8), the camera circling
    the table by 3°/frame, without fresh hypotheses (``fresh_every`` beyond the sequence: the
    motion model alone): under ``motion: static`` the mug's tracked yaw stays behind the
    camera's turn (the registration of its body does not see it); under ``scene`` the
    camera's motion, fitted to the objects' centres, turns the prediction with it."""
    from priorpose.eval.tracking import render_benchmark_sequences

    seq = render_benchmark_sequences(1, 6, 8, CAM, step_deg=3.0, split="val", nthreads=1)[0]
    mug = next(o.instance_id for o in seq[0].objects if o.category == "mug")
    errors = {}
    for motion in ("static", "scene"):
        tracker = PoseTracker(estimator, motion=motion, fresh_every=100)
        errors[motion] = []
        for f, rendered in enumerate(seq):
            dets, oids = _gt_dets(rendered)
            out = tracker.update(rendered.frame, dets)
            obj = next(o for o in out if oids[o.detection] == mug)
            errors[motion].append(_errors(rendered, mug, obj.pose)[0])
            if motion == "scene" and f > 0:  # the camera from the objects' centres
                assert tracker.scene["estimated"] and tracker.scene["outliers"] == []
                rot, trans = _motion_error(rendered, seq[f - 1], tracker.scene["motion"])
                assert rot < 1.0 and trans < 1.0, (f, rot, trans)
                rot, trans = _camera_error(rendered, seq[0], tracker.scene["camera"])
                assert rot < 2.5 and trans < 1.5, (f, rot, trans)
            if motion == "static":
                assert tracker.scene == {}
    # frame 1's prediction is frame 0's pose (no motion known yet); from frame 2 on the
    # camera's motion moves it (v10: static 3.3° on average there, scene 1.8°)
    assert max(errors["scene"][2:]) < 6.0, errors
    assert np.mean(errors["scene"][2:]) < np.mean(errors["static"][2:]) - 1.0, errors


@pytest.fixture(scope="module")
def moved_frames():
    """The ``frames`` scene, its bowl pushed 6 cm across the table before frame 3."""
    import dataclasses

    scene = sample_scene(8, CAM, split="test", n_objects=3, n_distractors=0)
    path = orbit_camera_path(scene, N_FRAMES, step_deg=2.0)
    push = scene.T_cam_from_world[:3, :3] @ np.array([0.06, 0.0, 0.0])
    moved = dataclasses.replace(scene, objects=[
        dataclasses.replace(o, translation=o.translation + push) if o.category == "bowl" else o
        for o in scene.objects])
    return (render_sequence(scene, path[:3], DepthNoise(), nthreads=1)
            + render_sequence(moved, path[3:], DepthNoise(), nthreads=1))


def test_scene_motion_an_object_moved_by_hand_does_not_move_the_camera(moved_frames,
                                                                       estimator):
    """The pushed bowl does not fit the camera motion the other two give: it is an outlier
    in the frame it moved (an inlier again after), and the camera's motion, the bottle and
    the camera (object) stay right."""
    tracker = PoseTracker(estimator, motion="scene")
    bowl = next(o.instance_id for o in moved_frames[0].objects if o.category == "bowl")
    for f, rendered in enumerate(moved_frames):
        dets, oids = _gt_dets(rendered)
        out = tracker.update(rendered.frame, dets)
        assert len(out) == 3 and [o.track_id for o in out] == [0, 1, 2]
        if f == 0:
            continue
        bowl_track = next(o.track_id for o in out if oids[o.detection] == bowl)
        rot, trans = _motion_error(rendered, moved_frames[f - 1], tracker.scene["motion"])
        assert tracker.scene["estimated"]
        assert tracker.scene["outliers"] == ([bowl_track] if f == 3 else []), f
        assert tracker.scene["objects"] == (2 if f == 3 else 3)
        # two objects left to fit on the frame of the push: a less certain motion
        max_rot, max_trans = (4.0, 2.0) if f == 3 else (1.5, 1.0)
        assert rot < max_rot and trans < max_trans, (f, rot, trans)
        for obj in out:
            rot, trans = _errors(rendered, oids[obj.detection], obj.pose)
            assert rot < 8.0 and trans < 2.0, (f, oids[obj.detection], rot, trans)


def test_scene_motion_falls_back_to_static_with_one_object(estimator):
    """One object cannot fix the camera's motion: no frame has one, and the poses are those of
    ``motion: static``, to the bit."""
    scene = sample_scene(3, CAM, split="test", n_objects=1, n_distractors=0)
    seq = render_sequence(scene, orbit_camera_path(scene, 5, step_deg=2.0), DepthNoise(),
                          nthreads=1)
    poses = {}
    for motion in ("static", "scene"):
        tracker = PoseTracker(estimator, motion=motion)
        poses[motion] = []
        for rendered in seq:
            dets, _ = _gt_dets(rendered)
            out = tracker.update(rendered.frame, dets)
            assert len(out) == 1
            poses[motion].append(out[0].pose)
            if motion == "scene":
                assert not tracker.scene["estimated"] and tracker.scene["objects"] == 0
                assert tracker.scene["coasting"] == 0
                np.testing.assert_array_equal(tracker.scene["camera"], np.eye(4))
    for a, b in zip(poses["static"], poses["scene"]):
        assert np.array_equal(a.rotation, b.rotation)
        assert np.array_equal(a.translation, b.translation)
    assert [p.extras["track"]["mode"] for p in poses["scene"]][0] == "new"

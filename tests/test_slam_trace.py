"""Recorded SLAM traces: the live run and its offline replay agree exactly; traces without ground
truth replay; files that are not traces are refused with the file named; the CLI replays."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import zipfile

import gymnasium as gym
import numpy as np
import pytest

from agents.policies import WallPusher
from slam_gym.slam_trace import SLAMInput, SLAMTrace, config_as_dict, replay
from slam_gym.wrappers import RecordSLAMTrace

STEPS = 250


def _record(tmp_path, seed=3, **kwargs):
    """One recorded WallPusher episode: the trace and the live estimates of every step (reset first)."""
    env = RecordSLAMTrace(gym.make("ScoutSLAM-v0", max_episode_steps=STEPS, observation_keys=("pose_estimate",),
                                   **kwargs), str(tmp_path))
    policy = WallPusher(seed=seed)
    obs, info = env.reset(seed=seed)
    live = [obs["pose_estimate"].astype(float)]
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
        live.append(obs["pose_estimate"].astype(float))
        done = terminated or truncated
    env.close()
    assert env.paths == [os.path.join(str(tmp_path), "episode-0000.npz")]
    return SLAMTrace.load(env.paths[0]), np.array(live), info


def test_replay_of_a_recorded_episode_gives_the_live_estimates_exactly(tmp_path):
    trace, live, info = _record(tmp_path)
    assert len(trace.steps) == STEPS + 1 and trace.has_truth
    assert any(s.bumped for s in trace.steps), "the WallPusher episode must press a wall"
    assert sum(len(s.contacts) for s in trace.steps) > 0
    result = replay(trace)
    # the observation holds float32 poses: the replay's float64 ones round to them
    np.testing.assert_array_equal(result.poses.astype(np.float32), live.astype(np.float32))
    s = result.summary
    assert s["steps"] == STEPS + 1 and s["n_features"] > 0
    assert s["n_duplicate_features"] == info["n_duplicate_features"]
    assert s["map_error"] == pytest.approx(info["map_error"], rel=1e-9)
    assert 0.0 <= s["pose_error_final"] < 1.0 and s["nees_median"] > 0.0
    assert result.lost.shape == result.relocalized.shape == (STEPS + 1,)
    assert result.lost.sum() == s["lost_steps"] and result.relocalized.sum() == s["relocations"]
    assert result.pairings.shape == result.wrong_pairings.shape == (STEPS + 1,)
    assert result.pairings.sum() > 0 and (result.wrong_pairings <= result.pairings).all()
    assert 100.0 * result.wrong_pairings.sum() / result.pairings.sum() == pytest.approx(s["wrong_pairings_percent"])


def test_a_different_configuration_replays_differently_and_known_association_needs_true_ids(tmp_path):
    trace, _, _ = _record(tmp_path)
    base = replay(trace)
    nn = replay(trace, {**trace.config, "association": "nn"})
    assert nn.summary["steps"] == base.summary["steps"]
    assert not np.array_equal(nn.poses, base.poses)
    for step in trace.steps:
        step.true_ids = None
    with pytest.raises(ValueError, match="true_ids"):
        replay(trace, {**trace.config, "association": "known"})


def test_a_trace_without_ground_truth_saves_loads_and_replays_without_error_metrics(tmp_path):
    trace, _, _ = _record(tmp_path)
    with_truth = replay(trace)
    for step in trace.steps:
        step.true_ids, step.true_pose = None, None
    trace.true_features = None
    path = str(tmp_path / "robot_log.npz")
    trace.save(path)
    with np.load(path, allow_pickle=False) as data:
        assert not {"true_ids", "true_pose", "true_features"} & set(data.files)
    loaded = SLAMTrace.load(path)
    assert not loaded.has_truth
    result = replay(loaded)
    np.testing.assert_array_equal(result.poses, with_truth.poses)
    assert "map_error" not in result.summary and "nees_median" not in result.summary
    assert result.summary["n_features"] == with_truth.summary["n_features"]
    np.testing.assert_array_equal(result.pairings, with_truth.pairings)
    assert not result.wrong_pairings.any()


def _rewrite(src: str, dst: str, **changes) -> None:
    with np.load(src, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    for key, value in changes.items():
        if value is None:
            arrays.pop(key)
        else:
            arrays[key] = value
    np.savez(dst, **arrays)


@pytest.mark.parametrize("change, message", [
    ({"u": None}, "missing arrays"),
    ({"format": np.array("something/else")}, "format"),
    ({"Q": np.zeros((3, 3))}, "Q has shape"),
    ({"scan_offsets": np.array([0, 1])}, "scan_offsets"),
    ({"meta": np.array("[1, 2]")}, "meta"),
    ({"meta": np.array("{not json")}, "Expecting|JSON|meta"),
    ({"true_ids": np.array([0.5])}, "true_ids"),
])
def test_a_file_that_is_not_a_trace_is_refused_naming_the_file(tmp_path, change, message):
    trace, _, _ = _record(tmp_path)
    bad = str(tmp_path / "bad.npz")
    _rewrite(os.path.join(str(tmp_path), "episode-0000.npz"), bad, **change)
    with pytest.raises(ValueError, match=message) as err:
        SLAMTrace.load(bad)
    assert "bad.npz" in str(err.value)


def test_true_ids_below_the_clutter_id_are_refused(tmp_path):
    _record(tmp_path)
    src = os.path.join(str(tmp_path), "episode-0000.npz")
    with np.load(src, allow_pickle=False) as data:
        ids = data["true_ids"].copy()
    ids[0] = -2
    bad = str(tmp_path / "bad.npz")
    _rewrite(src, bad, true_ids=ids)
    with pytest.raises(ValueError, match="bad.npz.*true_ids must be feature indices or -1"):
        SLAMTrace.load(bad)


def test_non_finite_values_pickles_and_non_zip_files_are_refused(tmp_path):
    trace, _, _ = _record(tmp_path)
    good = os.path.join(str(tmp_path), "episode-0000.npz")
    with np.load(good, allow_pickle=False) as data:
        z = data["z"].copy()
    z[0, 0] = np.nan
    _rewrite(good, str(tmp_path / "nan.npz"), z=z)
    with pytest.raises(ValueError, match="nan.npz.*non-finite"):
        SLAMTrace.load(str(tmp_path / "nan.npz"))
    # an object array needs pickle: loading it must not run it
    _rewrite(good, str(tmp_path / "pickle.npz"), meta=np.array([{"start_pose": [0, 0, 0]}], dtype=object))
    with pytest.raises(ValueError, match="pickle.npz"):
        SLAMTrace.load(str(tmp_path / "pickle.npz"))
    (tmp_path / "text.npz").write_text("not a zip file")
    with pytest.raises(ValueError, match="text.npz.*cannot be read"):
        SLAMTrace.load(str(tmp_path / "text.npz"))
    with pytest.raises(ValueError, match="missing.npz"):
        SLAMTrace.load(str(tmp_path / "missing.npz"))


def test_replay_of_a_trace_built_in_memory_checks_its_ground_truth_and_arguments(tmp_path):
    """A trace a researcher builds from a log of their own gets the checks a file gets: ids beyond
    the true features, a pose of two numbers or a NaN feature name the step or the field, as do a
    config of another type and a seed that is no non-negative integer (unchecked, they would
    crash in the metrics with an IndexError or a cKDTree error)."""
    trace, _, _ = _record(tmp_path)
    good = trace.steps[3]
    beyond = np.array(good.true_ids)
    beyond[0] = len(trace.true_features)
    for change, needle in (({"true_ids": beyond}, "trace step 3: true_ids name feature"),
                           ({"true_pose": np.zeros(2)}, "trace step 3: true_pose must be 3 finite numbers"),
                           ({"true_ids": np.array(good.true_ids)[:-1]}, "trace step 3: true_ids must have one id")):
        trace.steps[3] = SLAMInput(**{**good.__dict__, **change})
        with pytest.raises(ValueError, match=needle):
            replay(trace)
    trace.steps[3] = good
    features = trace.true_features
    trace.true_features = np.where(np.arange(len(features))[:, None] == 0, np.nan, features)
    with pytest.raises(ValueError, match="true_features must be finite"):
        replay(trace)
    trace.true_features = features
    with pytest.raises(TypeError, match="config must be a FeatureSLAMConfig"):
        replay(trace, config="nn")
    for seed in ("x", -1, 1.5):
        with pytest.raises(ValueError, match="seed"):
            replay(trace, seed=seed)
        with pytest.raises(ValueError, match="trace seed"):
            replay(SLAMTrace(**{**trace.__dict__, "seed": seed}))
    # what a log of one's own may hold is taken as meant: ids as integral floats or a list, an empty
    # scan with an empty list of ids, a seed of any size
    strict = SLAMTrace(**{**trace.__dict__, "steps": list(trace.steps)})
    blind = {"z": np.zeros((0, 2)), "attrs": np.zeros((0, 2)), "R": None, "true_ids": np.zeros(0, np.int64)}
    strict.steps[5] = SLAMInput(**{**trace.steps[5].__dict__, **blind})
    loose = SLAMTrace(**{**strict.__dict__, "steps": list(strict.steps)})
    loose.steps[3] = SLAMInput(**{**good.__dict__, "true_ids": [float(i) for i in good.true_ids]})
    loose.steps[5] = SLAMInput(**{**strict.steps[5].__dict__, "z": np.zeros(0), "true_ids": []})
    expected = replay(strict).summary
    assert replay(loose).summary["map_error"] == expected["map_error"] and "map_error" in expected
    assert replay(trace, seed=2**70).summary["steps"] == replay(trace, seed=np.uint64(2**64 - 1)).summary["steps"]


def test_pipes_devices_and_zips_zipfile_cannot_read_are_refused_naming_the_file(tmp_path):
    """A named pipe (opening it would wait for a writer) and a device (the zip directory is looked
    for at an end that never comes) are refused at once; so are an encrypted member, one of a
    compression zipfile lacks, an .npy header cut short and a start pose no float holds."""
    trace, _, _ = _record(tmp_path)
    good = os.path.join(str(tmp_path), "episode-0000.npz")
    if not hasattr(os, "mkfifo"):
        pytest.skip("no named pipes on this platform")
    outcome = []
    pipe = str(tmp_path / "pipe.npz")
    os.mkfifo(pipe)

    def load(path):
        try:
            SLAMTrace.load(path)
        except ValueError as exc:
            outcome.append(str(exc))

    for path in [pipe] + (["/dev/zero"] if os.path.exists("/dev/zero") else []):
        worker = threading.Thread(target=load, args=(path,), daemon=True)
        worker.start()
        worker.join(timeout=20)
        assert not worker.is_alive(), f"loading {path} does not return"
        assert outcome[-1].startswith(path) and "not a regular file" in outcome[-1]
    with zipfile.ZipFile(good) as src:
        members = [(info, src.read(info)) for info in src.infolist()]
    for name, flag, method in (("encrypted.npz", 0x1, None), ("method99.npz", 0, 99)):
        with zipfile.ZipFile(str(tmp_path / name), "w") as dst:
            for info, data in members:
                dst.writestr(info.filename, data)
        raw = bytearray((tmp_path / name).read_bytes())
        for signature, flag_at, method_at in ((b"PK\x03\x04", 6, 8), (b"PK\x01\x02", 8, 10)):
            at = raw.find(signature)
            while at >= 0:
                raw[at + flag_at] |= flag
                if method is not None:
                    raw[at + method_at:at + method_at + 2] = method.to_bytes(2, "little")
                at = raw.find(signature, at + 4)
        (tmp_path / name).write_bytes(bytes(raw))
        with pytest.raises(ValueError, match=f"{name}: cannot be read as a .npz file"):
            SLAMTrace.load(str(tmp_path / name))
    cut = bytes(b"\x93NUMPY\x01\x00" + (10).to_bytes(2, "little") + b"{'a': __im")
    with zipfile.ZipFile(str(tmp_path / "cut.npz"), "w") as dst:
        for info, data in members:
            dst.writestr(info.filename, cut if info.filename == "u.npy" else data)
    with pytest.raises(ValueError, match="cut.npz"):
        SLAMTrace.load(str(tmp_path / "cut.npz"))
    with np.load(good, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
    meta["start_pose"] = [10**400, 0, 0]
    _rewrite(good, str(tmp_path / "huge.npz"), meta=np.array(json.dumps(meta)))
    with pytest.raises(ValueError, match="huge.npz: meta start_pose must hold numbers"):
        SLAMTrace.load(str(tmp_path / "huge.npz"))


def test_a_trace_whose_arrays_would_not_fit_in_memory_is_refused_before_reading(tmp_path):
    trace, _, _ = _record(tmp_path)
    good = os.path.join(str(tmp_path), "episode-0000.npz")
    with pytest.raises(ValueError, match="episode-0000.npz.*bytes"):
        SLAMTrace.load(good, max_bytes=1000)
    # the limit counts the uncompressed arrays, so a small zip of zeros cannot blow it
    bomb = str(tmp_path / "bomb.npz")
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info.filename))
        dst.writestr("padding.npy", b"\0" * 50_000_000)
    assert os.path.getsize(bomb) < 1_000_000
    with pytest.raises(ValueError, match="bomb.npz.*bytes"):
        SLAMTrace.load(bomb, max_bytes=10_000_000)


def test_save_never_leaves_a_half_written_file(tmp_path, monkeypatch):
    trace, _, _ = _record(tmp_path)
    path = str(tmp_path / "episode-0000.npz")
    before = open(path, "rb").read()

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", fail)
    with pytest.raises(OSError, match="disk full"):
        trace.save(path)
    assert open(path, "rb").read() == before
    assert sorted(os.listdir(tmp_path)) == ["episode-0000.npz"]


def test_recording_every_episode_writes_one_file_each(tmp_path):
    env = RecordSLAMTrace(gym.make("ScoutSLAM-v0", max_episode_steps=20, observation_keys=("pose_estimate",)),
                          str(tmp_path), name_prefix="run")
    for seed in (1, 2):
        env.reset(seed=seed)
        for _ in range(20):
            env.step(np.array([0.5, 0.5], np.float32))
    env.close()
    assert [os.path.basename(p) for p in env.paths] == ["run-0000.npz", "run-0001.npz"]
    first, second = (SLAMTrace.load(p) for p in env.paths)
    assert len(first.steps) == len(second.steps) == 21
    assert first.source["episode"] == 0 and second.source["episode"] == 1
    assert not np.array_equal(first.steps[5].z, second.steps[5].z)


def test_a_configuration_holding_numpy_scalars_is_recorded_as_plain_json(tmp_path):
    from slam_gym.slam import FeatureSLAMConfig
    from slam_gym.slam.config import MemoryConfig

    config = FeatureSLAMConfig(memory=MemoryConfig(limit=np.int64(50)), joseph=np.bool_(True))
    env = RecordSLAMTrace(gym.make("ScoutSLAM-v0", slam_config=config, max_episode_steps=3,
                                   observation_keys=("pose_estimate",)), str(tmp_path))
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros(2, np.float32))
    env.close()
    loaded = SLAMTrace.load(env.paths[0])
    assert loaded.config["memory"]["limit"] == 50 and type(loaded.config["memory"]["limit"]) is int
    assert loaded.config["joseph"] is True


def test_recording_needs_the_feature_slam():
    with pytest.raises(ValueError, match="slam='ekf'"):
        RecordSLAMTrace(gym.make("ScoutSLAM-v0", slam="appearance"), "unused")
    assert not os.path.exists("unused")


def test_recording_refuses_a_directory_it_cannot_write_and_a_prefix_with_a_path(tmp_path):
    env = gym.make("ScoutSLAM-v0", observation_keys=("pose_estimate",))
    (tmp_path / "afile").write_text("")
    with pytest.raises(ValueError, match="afile: cannot write traces there"):
        RecordSLAMTrace(env, str(tmp_path / "afile"))
    for prefix in ("../escaped", "", None):
        with pytest.raises(ValueError, match="name_prefix"):
            RecordSLAMTrace(env, str(tmp_path / "ok"), name_prefix=prefix)
    with pytest.raises(TypeError, match="directory"):
        RecordSLAMTrace(env, 5)
    with pytest.raises(TypeError, match="gymnasium.Env"):
        RecordSLAMTrace(None, str(tmp_path / "ok"))
    env.close()


def test_the_cli_replays_a_trace_with_other_settings_and_refuses_a_bad_one(tmp_path):
    trace, _, _ = _record(tmp_path)
    path = os.path.join(str(tmp_path), "episode-0000.npz")
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "agents", "replay", path, "--association", "nn",
                          "--slam-config", '{"memory": {"limit": 40}}', "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    written = json.loads((out / "replay.json").read_text())
    assert written["config"]["association"] == "nn" and written["config"]["memory"]["limit"] == 40
    assert written["config"]["memory"]["tau"] == trace.config["memory"]["tau"]  # the group's other fields kept
    assert written["config"]["sensor"] == trace.config["sensor"]
    assert written["summary"]["steps"] == STEPS + 1
    assert "map_error" in run.stdout
    bad = subprocess.run([sys.executable, "-m", "agents", "replay", path, "--slam-config", '{"memry": {}}'],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "memry" in bad.stderr
    (tmp_path / "junk.npz").write_bytes(b"\x00" * 10)
    junk = subprocess.run([sys.executable, "-m", "agents", "replay", str(tmp_path / "junk.npz")],
                          capture_output=True, text=True, timeout=300)
    assert junk.returncode != 0 and "junk.npz" in junk.stderr and "Traceback" not in junk.stderr
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    (tmp_path / "latin1.json").write_bytes(b'{"memory": "\xff"}')
    (tmp_path / "afile").write_text("")
    blocked = tmp_path / "blocked"
    (blocked / "replay.json").mkdir(parents=True)  # the file to write is a directory
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
    meta["config"]["memory"]["bogus"] = 1
    recorded_bad = str(tmp_path / "bad-config.npz")
    _rewrite(path, recorded_bad, meta=np.array(json.dumps(meta)))
    for argv, needle in (([path, "--slam-config", str(deep)], "deep.json: not valid JSON"),
                         ([path, "--slam-config", str(tmp_path / "latin1.json")], "latin1.json: cannot be read as UTF-8"),
                         ([path, "--out", str(tmp_path / "afile")], "is a file, not a directory"),
                         ([path, "--seed", "-1"], "--seed: must be a non-negative integer"),
                         ([recorded_bad, "--association", "nn"], "bad-config.npz: its recorded SLAM settings"),
                         ([path, "--out", str(blocked)], "cannot write")):
        refused = subprocess.run([sys.executable, "-m", "agents", "replay", *argv], capture_output=True, text=True,
                                 timeout=300)
        assert refused.returncode != 0 and needle in refused.stderr and "Traceback" not in refused.stderr, refused.stderr


def test_a_log_with_its_own_noise_per_observation_and_no_ground_truth_replays_as_run(tmp_path):
    """A robot's log as a user would write it: point landmarks (zero bars), each observation's own
    noise, no ground truth; saved, loaded and replayed it gives the estimates of the direct run."""
    from slam_gym.slam import FeatureSLAM, FeatureSLAMConfig
    from slam_gym.slam_trace import SLAMInput
    from test_sensor_noise import RangeNoiseWorld

    world = RangeNoiseWorld(np.random.default_rng(5), clutter_rate=0.0)
    config = FeatureSLAMConfig(sensor=world.sensor_model())
    trace = SLAMTrace(world.start_pose(), world.noise(1.0)[0], config=config_as_dict(config), seed=5)
    slam = FeatureSLAM(config, np.random.default_rng(5))
    pose = world.start_pose()
    slam.reset(pose)
    direct = []
    for _ in range(150):
        u_true = world.loop_increment()
        u, Q = world.odometry(u_true)
        pose = world.move(pose, u_true)
        z, _, _, R = world.scan(pose)
        attrs = np.zeros((len(z), 2))
        direct.append(slam.step(u, Q, z, attrs, R).pose)
        trace.steps.append(SLAMInput(u, Q, z, attrs, False, np.zeros((0, 2)), R=R))
    path = str(tmp_path / "log.npz")
    trace.save(path)
    loaded = SLAMTrace.load(path)
    assert not loaded.has_truth and loaded.steps[3].R.shape == (len(loaded.steps[3].z), 2, 2)
    result = replay(loaded)
    np.testing.assert_array_equal(result.poses, np.array(direct))
    assert set(result.summary) == {"steps", "n_features", "lost_steps", "losses", "relocations", "ms_per_step",
                                   "features_merged", "noise_scale", "candidates_promoted", "candidates_merged",
                                   "candidates_dropped"}
    # a noise that is not a covariance is refused, naming the step
    loaded.steps[7].R = -loaded.steps[7].R
    with pytest.raises(ValueError, match="step 7.*positive definite"):
        replay(loaded)


def test_an_array_header_declaring_a_huge_shape_and_a_corrupt_stream_are_refused(tmp_path):
    trace, _, _ = _record(tmp_path)
    good = os.path.join(str(tmp_path), "episode-0000.npz")
    # a few bytes whose header says (2e11, 2) float64: numpy would allocate 3 TiB before reading
    huge = str(tmp_path / "huge.npz")
    header = {"descr": "<f8", "fortran_order": False, "shape": (200_000_000_000, 2)}
    import io
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(huge, "w") as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info.filename) if info.filename != "z.npy" else buf.getvalue())
    with pytest.raises(ValueError, match="huge.npz.*bytes"):
        SLAMTrace.load(huge)
    # a deflate stream with bytes flipped
    corrupt = str(tmp_path / "corrupt.npz")
    data = bytearray(open(good, "rb").read())
    with zipfile.ZipFile(good) as src:
        info = src.getinfo("z.npy")
        start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 200
    for k in range(start, start + 64):
        data[k] ^= 0xFF
    open(corrupt, "wb").write(bytes(data))
    with pytest.raises(ValueError, match="corrupt.npz"):
        SLAMTrace.load(corrupt)


def test_members_that_dodge_the_size_count_deep_meta_and_unsigned_offsets_are_refused(tmp_path):
    import io
    _record(tmp_path)
    good = os.path.join(str(tmp_path), "episode-0000.npz")
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (10**12, 3)})
    # numpy serves a member "u" as the array u: it must be counted (here: refused) like "u.npy"
    plain_name = str(tmp_path / "plain.npz")
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(plain_name, "w") as dst:
        for info in src.infolist():
            if info.filename != "u.npy":
                dst.writestr(info.filename, src.read(info.filename))
        dst.writestr("u", buf.getvalue())
    with pytest.raises(ValueError, match="plain.npz.*'u' is not a .npy array"):
        SLAMTrace.load(plain_name)
    # a negative dimension would subtract from the total
    negative = io.BytesIO()
    np.lib.format.write_array_header_1_0(negative, {"descr": "<f8", "fortran_order": False, "shape": (-10**12, 3)})
    neg_name = str(tmp_path / "negative.npz")
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(neg_name, "w") as dst:
        for info in src.infolist():
            data = {"u.npy": buf.getvalue(), "true_features.npy": negative.getvalue()}.get(info.filename)
            dst.writestr(info.filename, data if data is not None else src.read(info.filename))
    with pytest.raises(ValueError, match="negative.npz.*declares the shape"):
        SLAMTrace.load(neg_name)
    with np.load(good, allow_pickle=False) as data:
        offsets = data["scan_offsets"].copy()
    _rewrite(good, str(tmp_path / "deep.npz"), meta=np.array("[" * 100_000 + "]" * 100_000))
    with pytest.raises(ValueError, match="deep.npz.*meta is not valid JSON"):
        SLAMTrace.load(str(tmp_path / "deep.npz"))
    offsets[3] = offsets[-1]  # out of order, in an unsigned type whose differences wrap
    _rewrite(good, str(tmp_path / "unsigned.npz"), scan_offsets=offsets.astype(np.uint64))
    with pytest.raises(ValueError, match="unsigned.npz.*scan_offsets"):
        SLAMTrace.load(str(tmp_path / "unsigned.npz"))
    with pytest.raises(TypeError, match="path must be a str"):
        SLAMTrace.load(3)


def test_save_refuses_what_load_would_refuse_and_keeps_the_file_it_would_replace(tmp_path):
    trace, _, _ = _record(tmp_path)
    path = os.path.join(str(tmp_path), "episode-0000.npz")
    before = open(path, "rb").read()
    good_step = trace.steps[1]
    for change, message in (({"z": np.zeros((4, 3))}, "trace step 1: z has shape"),
                            ({"u": np.zeros(2)}, "trace step 1: u has shape"),
                            ({"true_ids": np.zeros(len(good_step.z) + 1, np.int64)}, "trace step 1: true_ids"),
                            ({"z": np.full_like(good_step.z, np.nan)}, "non-finite"),
                            ({"bumped": "no"}, "trace step 1: bumped must be a bool"),
                            # ground truth for some steps only: saved, it would be dropped for all
                            ({"true_ids": None}, "step 1 has no true_ids though step 0 has"),
                            ({"true_pose": None}, "step 1 has no true_pose though step 0 has")):
        trace.steps[1] = SLAMInput(**{**good_step.__dict__, **change})
        with pytest.raises(ValueError, match=message):
            trace.save(path)
        assert open(path, "rb").read() == before
    trace.steps[1] = SLAMInput(**{**good_step.__dict__, "attrs": None})  # point landmarks: zero bars
    trace.save(str(tmp_path / "points.npz"))
    assert np.array_equal(SLAMTrace.load(str(tmp_path / "points.npz")).steps[1].attrs, np.zeros((len(good_step.z), 2)))
    # what FeatureSLAM.step takes is saved too: a bumper of 0/1, one R for the step, ids as floats
    m = len(good_step.z)
    trace.steps[1] = SLAMInput(**{**good_step.__dict__, "bumped": 1, "R": np.diag([1e-4, 2e-4]),
                                  "true_ids": np.asarray(good_step.true_ids, float)})
    trace.save(str(tmp_path / "loose.npz"))
    step = SLAMTrace.load(str(tmp_path / "loose.npz")).steps[1]
    assert step.bumped is True and step.R.shape == (m, 2, 2) and np.array_equal(step.true_ids, good_step.true_ids)


def test_a_saved_trace_is_an_ordinary_readable_file(tmp_path):
    trace, _, _ = _record(tmp_path)
    mask = os.umask(0o022)
    os.umask(mask)
    mode = os.stat(os.path.join(str(tmp_path), "episode-0000.npz")).st_mode & 0o777
    assert mode == 0o666 & ~mask


def test_a_trace_recorded_before_the_invariant_ekf_replays_with_the_filter_it_ran(tmp_path):
    """A stored configuration without ``invariant_ekf`` is read with it False (the first-estimate
    EKF those runs used), not with the field's default."""
    trace, _, _ = _record(tmp_path)
    assert trace.config["invariant_ekf"] is True
    del trace.config["invariant_ekf"]
    path = str(tmp_path / "old.npz")
    trace.save(path)
    old = SLAMTrace.load(path)
    assert old.config["invariant_ekf"] is False
    fej = replay(old)
    np.testing.assert_array_equal(fej.poses, replay(old, {**old.config, "invariant_ekf": False}).poses)
    assert not np.array_equal(fej.poses, replay(old, {**old.config, "invariant_ekf": True}).poses)

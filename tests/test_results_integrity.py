"""Results integrity under careless and hostile use: CRLF streams, corrupt lines, repeated
arguments, concurrent runs, unwritable or full disks, dying parents, conflicting settings."""

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from agents.cli import main
from agents.results_io import ResultsError, append_jsonl, read_jsonl
from agents.runner import run_tasks

FAST = ["--config", "slam=odometry,camera_shape=[36,64]", "--max-steps", "30", "--workers", "1"]


def echo(x):
    return [{"y": x}]


def test_crlf_stream_with_a_torn_last_line_keeps_every_whole_row(tmp_path):
    path = tmp_path / "rows.jsonl"
    rows = [{"a": i, "text": "x" * i} for i in range(6)]
    path.write_bytes(b"".join(json.dumps(r).encode() + b"\r\n" for r in rows) + b'{"a": 6, "te')
    assert read_jsonl(str(path)) == rows
    assert path.read_bytes().endswith(b"\r\n")  # cut exactly at the torn line, no byte of a row lost
    append_jsonl(str(path), {"a": 7})
    assert read_jsonl(str(path)) == rows + [{"a": 7}]


@pytest.mark.parametrize("middle, message", [
    (b'{"a": ', "2: corrupt results line \\(not JSON\\)"),
    (b"[1, 2]", "2: a results line must be a JSON object"),
    (b'{"a": "\xff\xfe"}', "2: corrupt results line \\(not UTF-8\\)"),
])
def test_corrupt_lines_are_one_line_errors_with_file_and_line(tmp_path, middle, message):
    path = tmp_path / "rows.jsonl"
    path.write_bytes(b'{"a": 1}\n' + middle + b'\n{"a": 3}\n')
    with pytest.raises(ResultsError, match=message) as info:
        read_jsonl(str(path))
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_a_row_missing_a_metric_names_file_and_line(tmp_path):
    out = tmp_path / "ev"
    out.mkdir()
    row = {"policy": "random", "layout": "office", "seed": 0, "config": {"slam": "odometry", "camera_shape": [36, 64]},
           "max_steps": 30}
    (out / "episodes.jsonl").write_text(json.dumps(row) + "\n")
    with pytest.raises(SystemExit, match=r"episodes.jsonl:1: results line lacks coverage"):
        main(["eval", "--policy", "random", "--seeds", "0", "--out", str(out)] + FAST)


def test_long_secret_lines_are_not_echoed(tmp_path):
    path = tmp_path / "rows.jsonl"
    path.write_bytes(b"root:x:0:0:" + b"s" * 200 + b"\n{}\n")
    with pytest.raises(ResultsError) as info:
        read_jsonl(str(path))
    assert len(str(info.value)) < len(str(path)) + 120


def test_repeated_arguments_run_each_episode_once(tmp_path):
    out = tmp_path / "ev"
    assert main(["eval", "--policy", "random,random", "--layout", "office,office", "--seeds", "0-1,1",
                 "--out", str(out)] + FAST + ["--config", "slam=odometry,camera_shape=[36,64]"]) == 0
    rows = read_jsonl(str(out / "episodes.jsonl"))
    assert sorted(r["seed"] for r in rows) == [0, 1]
    assert "| random | office |" in (out / "summary.md").read_text()


def test_a_second_run_on_the_same_stream_fails_at_once(tmp_path):
    import fcntl

    stream = tmp_path / "rows.jsonl"
    with open(str(stream) + ".lock", "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(ResultsError, match="another run"):
            run_tasks([({"x": 1}, echo, {"x": 1})], str(stream), ("x",))
    assert not stream.exists()
    assert run_tasks([({"x": 1}, echo, {"x": 1})], str(stream), ("x",)) == [{"y": 1, "x": 1}]


def test_an_unwritable_output_is_refused_before_any_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    calls = []

    def work(x):
        calls.append(x)
        return [{"y": x}]

    with pytest.raises(ResultsError, match="cannot write results"):
        run_tasks([({"x": 1}, work, {"x": 1})], str(blocker / "out" / "rows.jsonl"), ("x",))
    assert calls == []


def test_a_full_disk_stops_with_one_line_and_keeps_what_was_written(tmp_path, monkeypatch):
    stream = tmp_path / "rows.jsonl"
    real_fsync, writes = os.fsync, []

    def fsync(fd):
        writes.append(fd)
        if len(writes) == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    with pytest.raises(ResultsError, match="No space left on device") as info:
        run_tasks([({"x": x}, echo, {"x": x}) for x in range(5)], str(stream), ("x",))
    assert "\n" not in str(info.value)
    monkeypatch.setattr(os, "fsync", real_fsync)
    kept = read_jsonl(str(stream))
    assert [r["x"] for r in kept][:2] == [0, 1] and len({r["x"] for r in kept}) == len(kept)


def test_settings_the_task_sets_or_a_model_fixes_are_not_accepted_in_config(tmp_path):
    with pytest.raises(SystemExit, match="--max-steps"):
        main(["eval", "--policy", "random", "--config", "max_episode_steps=5", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="--layout"):
        main(["eval", "--policy", "random", "--config", "layout=random", "--out", str(tmp_path)])
    from agents.rl import BASELINE_MODEL

    if not os.path.isfile(BASELINE_MODEL):
        pytest.skip("no shipped model")
    with pytest.raises(SystemExit, match="trained with observation_keys"):
        main(["eval", "--policy", f"ppo:{BASELINE_MODEL}", "--config", 'observation_keys=["odometry","ranges"]',
              "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="observation space"):  # a setting the model's JSON does not name
        main(["eval", "--policy", f"ppo:{BASELINE_MODEL}", "--config", "local_map_size=32", "--out", str(tmp_path)])


@pytest.mark.parametrize("argv, message", [
    (["eval", "--seeds", "0-100000000"], "at most"),
    (["memory", "--limits", "0"], "at least 1"),
    (["memory", "--laps", "-1"], "--laps"),
    (["memory", "--freshness-probability", "2"], "--freshness-probability"),
])
def test_bad_arguments_fail_before_any_work(tmp_path, argv, message):
    start = time.perf_counter()
    with pytest.raises(SystemExit, match=message):
        main(argv + ["--out", str(tmp_path)])
    assert time.perf_counter() - start < 5.0
    assert not (tmp_path / "memory.jsonl").exists()


def test_workers_are_capped_at_cpus_and_tasks(tmp_path, capsys):
    rows = run_tasks([({"x": x}, echo, {"x": x}) for x in range(2)], str(tmp_path / "r.jsonl"), ("x",), workers=1000)
    assert sorted(r["x"] for r in rows) == [0, 1]
    assert "1000 workers asked" in capsys.readouterr().err


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="a pool needs two CPUs (workers are capped at the CPUs)")
def test_pool_workers_die_with_their_parent(tmp_path):
    """SIGKILL to the process that runs the pool: its workers must not live on."""
    script = tmp_path / "parent.py"
    pids = tmp_path / "pids"
    pids.mkdir()
    script.write_text(textwrap.dedent(f"""
        import os, sys, time
        sys.path.insert(0, {str(os.path.dirname(os.path.abspath(__file__)))!r})
        from agents.runner import run_tasks
        from test_results_integrity import sleeper
        if __name__ == "__main__":  # spawned workers import this module again
            run_tasks([({{"x": x}}, sleeper, {{"x": x, "folder": {str(pids)!r}}}) for x in range(2)],
                      {str(tmp_path / "r.jsonl")!r}, ("x",), workers=2)
    """))
    parent = subprocess.Popen([sys.executable, str(script)])
    deadline = time.time() + 120
    while len(os.listdir(pids)) < 2 and time.time() < deadline:
        time.sleep(0.2)
    workers = [int(name) for name in os.listdir(pids)]
    assert len(workers) == 2
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 20
    alive = workers
    while alive and time.time() < deadline:
        time.sleep(0.2)
        alive = [pid for pid in workers if _alive(pid)]
    assert not alive, f"workers {alive} outlived their parent"


def sleeper(x, folder):
    open(os.path.join(folder, str(os.getpid())), "w").close()
    time.sleep(300)
    return [{"y": x}]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False

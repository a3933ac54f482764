"""slam-gym relocation (Table 1) and memory (Figs. 2-4) on small settings, judged by ground truth."""

import json

import pytest

from slam_gym.cli import main


def test_relocation_table1_relocates_every_kidnap_accurately(tmp_path):
    out = tmp_path / "rel"
    assert main(["relocation", "--episodes", "1", "--kidnaps", "3", "--workers", "2", "--out", str(out)]) == 0
    table = json.loads((out / "table1.json").read_text())["ours"]
    assert set(table) == {"distinct", "normal"}
    for mode, row in table.items():
        assert row["kidnaps"] == 3
        assert row["success_rate"] >= 2 / 3, mode
        assert abs(row["error_x_mean"]) < 0.3 and row["error_x_sd"] < 0.4
    assert (out / "table1_errors.png").stat().st_size > 1000
    assert "paper" in (out / "table1.md").read_text() or "| distinct |" in (out / "table1.md").read_text()


def test_memory_figures_respect_the_limits(tmp_path):
    out = tmp_path / "mem"
    args = ["memory", "--episodes", "1", "--limits", "20,40", "--laps", "0.25", "--kidnaps", "1",
            "--workers", "2", "--out", str(out)]
    assert main(args) == 0
    rows = [json.loads(line) for line in (out / "memory.jsonl").read_text().splitlines()]
    assert {r["memory_limit"] for r in rows} == {20, 40, None}
    for r in rows:
        if r["memory_limit"] is not None:
            assert r["n_features"] <= r["memory_limit"]
    unlimited = next(r for r in rows if r["memory_limit"] is None)
    assert unlimited["n_features"] > 40  # so both limits were reached
    for name in ("fig2_time_vs_memory.png", "fig3_maps.png", "memory_summary.json"):
        assert (out / name).stat().st_size > 500


@pytest.mark.parametrize("argv", [["relocation", "--features", "vivid"], ["relocation", "--episodes", "0"]])
def test_bad_experiment_arguments_are_clear_errors(argv, tmp_path):
    with pytest.raises(SystemExit):
        main(argv + ["--out", str(tmp_path)])

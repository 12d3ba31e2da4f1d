"""``cbfqp figures`` writes every README figure from the committed results (short episodes)."""

from __future__ import annotations

from pathlib import Path

from PIL import Image

from models.experiments.cli import main
from models.experiments.figures import FIGURES, TRAJECTORY_METHODS

ROOT = Path(__file__).resolve().parent.parent


def test_figures_are_written_from_the_committed_results(tmp_path, capsys):
    argv = ["figures", "--out", str(tmp_path), "--results", str(ROOT / "results" / "table1"),
            "--bench-json", str(ROOT / "docs" / "bench" / "solvers.json"),
            "--time-limit-s", "1.5"]  # fmt: skip
    assert main(argv) == 0
    written = {p.name for p in tmp_path.iterdir()}
    trained = {
        f"trajectories_{m}.png"
        for m in TRAJECTORY_METHODS
        if (ROOT / "results" / "table1" / m / "train_4" / "seed0" / "policy.pt").exists()
    }
    assert set(FIGURES) | trained == written
    for name in written:
        with Image.open(tmp_path / name) as image:
            assert image.size[0] > 100 and image.size[1] > 100
            if name.endswith(".gif"):
                assert image.n_frames > 3  # 1.5 s at 5 frames per second
    printed = capsys.readouterr().out
    assert all(name in printed for name in written)


def test_missing_bench_json_names_the_command(tmp_path, capsys):
    code = None
    try:
        main(["figures", "--out", str(tmp_path), "--bench-json", str(tmp_path / "none.json")])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    assert "cbfqp bench solvers --json" in capsys.readouterr().err

"""tools/compact_results.py and the reader of what it writes (docs/results/README.md)."""

import importlib.util
import io
import lzma
from pathlib import Path

import numpy as np

from uavnav.experiments import stats

TOOL = Path(__file__).resolve().parents[1] / "tools" / "compact_results.py"
HEADER = (
    "episode,return,steps,success,collision,min_signal,max_progress,alpha,epsilon,lr,loss,"
    "smoothed_loss,env_steps,wall_time"
)
ROWS = [
    "1,-17.613608724927413,40,0,0,0.3218079493316539,4,nan,0.9970347203425188,"
    "1.3211695822723649e-06,nan,nan,40,0.0017334666998067405",
    "2,104.25000000000003,28,1,0,0.5,28,0.5,0.05,0.0003,3.636472672224045,3.636472672224045,68,"
    "12.34567891",
]


def load_tool():
    spec = importlib.util.spec_from_file_location("compact_results", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_compacted_metrics_keep_the_report_columns_exact(tmp_path):
    run = tmp_path / "runs" / "dqn" / "seed-0"
    run.mkdir(parents=True)
    (run / "metrics.csv").write_text("\n".join([HEADER, *ROWS]) + "\n")
    (run / "summary.json").write_text("{}")
    cut = tmp_path / "runs" / "dqn" / "seed-1"  # a run cut short: no summary.json
    cut.mkdir()
    (cut / "metrics.csv").write_text("\n".join([HEADER, *ROWS]) + "\n")
    tool = load_tool()
    assert tool.main([str(tmp_path)]) == 0
    assert not (run / "metrics.csv").exists(), "the plain metrics.csv must be replaced"
    assert (cut / "metrics.csv").read_text().splitlines()[1] == ROWS[0], "a cut run was compacted"
    packed = (run / "metrics.csv.xz").read_bytes()
    lines = lzma.decompress(packed).decode().splitlines()
    # by hand: counts verbatim, return to 6 digits, wall_time to 3 decimals, diagnostics to 4
    assert lines[1] == "1,-17.6136,40,0,0,0.3218,4,nan,0.997,1.321e-06,nan,nan,40,0.002"
    assert lines[2] == "2,104.25,28,1,0,0.5,28,0.5,0.05,0.0003,3.636,3.636,68,12.346"
    m = stats.read_metrics(run)  # reads metrics.csv.xz where metrics.csv is absent
    assert m["return"].tolist() == [-17.6136, 104.25]
    assert m["env_steps"].tolist() == [40.0, 68.0] and m["success"].tolist() == [0.0, 1.0]
    assert np.isnan(m["alpha"][0]) and m["wall_time"][1] == 12.346
    assert tool.main([str(tmp_path)]) == 0  # a compacted file compacted again: the same bytes
    assert (run / "metrics.csv.xz").read_bytes() == packed


def test_plain_metrics_win_over_compressed(tmp_path):
    (tmp_path / "metrics.csv").write_text("episode,return\n1,2.5\n")
    (tmp_path / "metrics.csv.xz").write_bytes(lzma.compress(b"episode,return\n1,9.0\n"))
    assert stats.read_metrics(tmp_path)["return"].tolist() == [2.5], (
        "metrics.csv must be read first"
    )


def test_no_metrics_is_refused_in_one_line(tmp_path, capsys):
    assert load_tool().main([str(tmp_path)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_figures_become_256_colour_pngs_with_the_same_pixels(tmp_path):
    from PIL import Image

    pixels = np.zeros((20, 30, 3), np.uint8)
    pixels[:, 10:] = (31, 119, 180)  # three colours: a palette holds them exactly
    pixels[5:8] = (255, 255, 255)
    path = tmp_path / "figures" / "fig.png"
    path.parent.mkdir()
    Image.fromarray(pixels).convert("RGBA").save(path)
    tool = load_tool()
    assert tool.main([str(tmp_path)]) == 0
    image = Image.open(path)
    assert image.mode == "P", "not re-encoded with a palette"
    assert (np.asarray(image.convert("RGB")) == pixels).all()
    packed = path.read_bytes()
    assert tool.main([str(tmp_path)]) == 0 and path.read_bytes() == packed


def test_save_figure_writes_a_palette_png(tmp_path):
    import matplotlib.pyplot as plt
    from PIL import Image

    from uavnav.experiments.plots import save_figure

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    assert Image.open(save_figure(fig, tmp_path / "f.png")).mode == "P"


def test_a_transparent_figure_is_kept_as_it_is():
    from PIL import Image

    from uavnav.experiments.plots import palette_png

    pixels = np.zeros((4, 4, 4), np.uint8)
    pixels[..., 3] = 128  # half transparent: a palette without alpha would lose it
    out = io.BytesIO()
    Image.fromarray(pixels, "RGBA").save(out, format="PNG")
    assert palette_png(out.getvalue()) == out.getvalue()

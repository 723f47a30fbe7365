"""Training/evaluation figures: loss curves, metric bars with CIs, distributions."""

import imageio.v3 as iio
import numpy as np
import pytest
from matplotlib.container import BarContainer

from hoisynth.errors import HoisynthError
from hoisynth.viz import plots


def _non_blank(path, min_fraction=0.01):
    img = iio.imread(path)[..., :3]
    ink = (img < 245).any(-1).mean()
    colours = len(np.unique(img.reshape(-1, 3)[::7], axis=0))
    return ink > min_fraction and colours > 10


def test_ema_matches_the_closed_form():
    rng = np.random.default_rng(0)
    y = rng.normal(size=50)
    w = 0.8
    s = plots.ema_smooth(y, w)
    for t in (0, 1, 10, 49):
        k = np.arange(t + 1)
        weights = (1 - w) * w ** (t - k)
        assert np.isclose(s[t], (weights * y[: t + 1]).sum() / (1 - w ** (t + 1)))
    assert np.allclose(plots.ema_smooth(np.full(20, 3.0), 0.95), 3.0)  # debiased: no ramp
    gap = plots.ema_smooth(np.array([1.0, np.nan, 3.0]), 0.5)
    assert np.isnan(gap[1]) and np.isclose(gap[2], (0.25 * 1 + 0.5 * 3) / 0.75)
    with pytest.raises(HoisynthError):
        plots.ema_smooth(y, 1.0)


def test_loss_curves_from_csv_with_gaps(tmp_path):
    steps = np.arange(0, 300, 10)
    train = np.exp(-steps / 100) + 0.01
    lines = ["step,loss,val_loss,note"]
    for i, (s, v) in enumerate(zip(steps, train, strict=True)):
        val = f"{1.1 * v:.6f}" if i % 5 == 0 else ""
        lines.append(f"{s},{v:.6f},{val},x")
    csv = tmp_path / "log.csv"
    csv.write_text("\n".join(lines) + "\n")
    series = plots.read_loss_csv(csv)
    assert list(series) == ["loss", "val_loss"]  # the text column is not a series
    assert np.allclose(series["loss"][0], steps) and np.allclose(
        series["loss"][1], train, atol=1e-6
    )
    assert np.allclose(series["val_loss"][0], steps[::5])
    fig = plots.plot_loss_curves(csv, tmp_path / "loss.png", log_y=True, smoothing=0.6)
    assert _non_blank(tmp_path / "loss.png")
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    # raw + smoothed line per series; the smoothed val curve uses weight 0.6**5 per point
    assert len(ax.lines) == 4
    val_x, val_y = series["val_loss"]
    assert np.allclose(ax.lines[3].get_ydata(), plots.ema_smooth(val_y, 0.6**5))
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["loss", "val_loss"]


def test_loss_curves_from_dict_and_bad_inputs(tmp_path):
    fig = plots.plot_loss_curves(
        {"a": [3.0, 2.0, 1.5], "b": ([0, 2, 4], [1.0, 0.5, 0.2])}, tmp_path / "d.png"
    )
    ax = fig.axes[0]
    assert ax.get_yscale() == "linear"
    assert np.allclose(ax.lines[0].get_xdata(), [0, 1, 2])
    assert np.allclose(ax.lines[1].get_xdata(), [0, 2, 4])
    with pytest.raises(HoisynthError, match="log_y"):
        plots.plot_loss_curves({"a": [1.0, 0.0]}, tmp_path / "e.png", log_y=True)
    with pytest.raises(HoisynthError, match="does not exist"):
        plots.plot_loss_curves(tmp_path / "none.csv", tmp_path / "e.png")
    with pytest.raises(HoisynthError, match=r"\.png"):
        plots.plot_loss_curves({"a": [1.0]}, tmp_path / "e.jpg")
    with pytest.raises(HoisynthError, match="not found"):
        plots.plot_loss_curves({"a": [1.0]}, tmp_path / "e.png", columns=["b"])
    (tmp_path / "text.csv").write_text("step,name\n1,abc\n")
    with pytest.raises(HoisynthError, match="numeric"):
        plots.plot_loss_curves(tmp_path / "text.csv", tmp_path / "e.png")
    assert not (tmp_path / "e.png").exists()


def test_metric_bars_heights_and_error_bars(tmp_path):
    table = {
        "diffusion": {"penetration_mm": (3.0, 0.5), "contact": (0.7, 0.05)},
        "flow": {"penetration_mm": (2.0, 0.25), "contact": (0.8, 0.1)},
        "gt": {"penetration_mm": 1.0},
    }
    fig = plots.plot_metric_bars(table, tmp_path / "bars.png", lower_is_better={"contact": False})
    assert _non_blank(tmp_path / "bars.png")
    pen, con = fig.axes
    assert pen.get_title() == "penetration_mm" and "higher" in con.get_title()
    assert np.allclose([p.get_height() for p in pen.patches], [3.0, 2.0, 1.0])
    heights = [p.get_height() for p in con.patches]
    assert np.allclose(heights[:2], [0.7, 0.8]) and np.isnan(heights[2])
    # the error bars span mean -/+ ci
    (bars,) = [c for c in pen.containers if isinstance(c, BarContainer)]
    segs = bars.errorbar.lines[2][0].get_segments()
    spans = sorted((float(s[:, 1].min()), float(s[:, 1].max())) for s in segs)
    assert np.allclose(spans, sorted([(2.5, 3.5), (1.75, 2.25), (1.0, 1.0)]))
    with pytest.raises(HoisynthError, match="mean, ci"):
        plots.plot_metric_bars({"m": {"x": "bad"}}, tmp_path / "b2.png")
    with pytest.raises(HoisynthError, match="empty"):
        plots.plot_metric_bars({}, tmp_path / "b2.png")


def test_distribution_plots(tmp_path):
    rng = np.random.default_rng(1)
    values = {"a": rng.normal(0, 1, 400), "b": np.append(rng.normal(2, 0.5, 300), np.nan)}
    fig = plots.plot_distribution(values, tmp_path / "h.png", bins=20, xlabel="penetration")
    assert _non_blank(tmp_path / "h.png")
    ax = fig.axes[0]
    # stepfilled + step histogram per method; densities integrate to 1
    filled = [p for p in ax.patches if p.get_fill()]
    assert len(filled) == 2
    for patch in filled:  # area under each density outline (shoelace formula) is 1
        x, y = patch.get_xy().T
        assert np.isclose(0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))), 1.0)
    assert "b (n=300)" in [t.get_text() for t in ax.get_legend().get_texts()]
    plots.plot_distribution(values, tmp_path / "b.png", kind="box")
    assert _non_blank(tmp_path / "b.png")
    with pytest.raises(HoisynthError, match="kind"):
        plots.plot_distribution(values, tmp_path / "x.png", kind="pie")
    with pytest.raises(HoisynthError, match="no finite"):
        plots.plot_distribution({"a": [np.nan]}, tmp_path / "x.png")

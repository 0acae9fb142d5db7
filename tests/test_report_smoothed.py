"""The report draws a smoothed estimate beside the filtered one (columns of `fmukf run --smooth`)."""

import numpy as np

from fmukf import report
from fmukf.report import figures


def test_states_figure_has_filtered_and_smoothed_bands(tmp_path, monkeypatch):
    t = np.linspace(0.0, 1.0, 11)
    est = {"time": t, "x": np.sin(t), "x:sd": np.full(11, 0.2), "x:smoothed": np.sin(t) + 0.01,
           "x:smoothed_sd": np.full(11, 0.1), "y": np.sin(t), "y:innovation": np.zeros(11),
           "nis": np.ones(11)}
    drawn = {}

    def keep(fig, path):
        drawn[path.name] = fig
    monkeypatch.setattr(figures, "save", keep)
    report.write_report(est, None, tmp_path / "r")
    ax = drawn["states.png"].axes[0]
    labels = ax.get_legend_handles_labels()[1]
    assert labels[:4] == ["filtered", "±3 sd", "smoothed", "±3 sd (smoothed)"]
    lines = {ln.get_label(): ln.get_ydata() for ln in ax.get_lines()}
    np.testing.assert_array_equal(lines["smoothed"], est["x:smoothed"])
    # the smoothed band is the smoothed mean ±3 smoothed sd
    band = ax.collections[1].get_paths()[0].vertices[:, 1]
    assert np.isclose(band.max(), (est["x:smoothed"] + 0.3).max())


def test_plain_estimates_keep_their_label(tmp_path, monkeypatch):
    t = np.linspace(0.0, 1.0, 11)
    est = {"time": t, "x": np.sin(t), "x:sd": np.full(11, 0.2)}
    drawn = {}
    monkeypatch.setattr(figures, "save", lambda fig, path: drawn.setdefault(path.name, fig))
    report.write_report(est, None, tmp_path / "r")
    assert drawn["states.png"].axes[0].get_legend_handles_labels()[1][0] == "estimate"

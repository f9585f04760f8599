"""`bench plot` on the hand-made database: every figure is written, non-empty, deterministic, embedded."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from bench.cli import main
from bench.report import model, plots
from tests.fixtures import fixture_db

STEMS = ["learning_curves_HopperBulletEnv-v0", "learning_curves_Walker2DBulletEnv-v0", "aggregate_iqm",
         "probability_of_improvement"]


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Path:
    """``<tmp>/results`` with the fixture database, after `bench plot` and `bench leaderboard`."""
    out = tmp_path_factory.mktemp("x") / "results"
    fixture_db.build(f"sqlite:///{out / 'overbench.db'}").close()
    assert main(["plot", "--out", str(out / "plots")]) == 0  # database found beside plots/
    assert main(["leaderboard", "--out", str(out)]) == 0
    return out


def instrument_pngs(results: Path) -> list[str]:
    """The PNGs of bench.report.instrument_plots."""
    return sorted(p.name for p in (results / "plots").glob("*.png") if p.stem not in STEMS)


def test_every_plot_file_is_produced_and_non_empty(results):
    files = sorted(p.name for p in (results / "plots").iterdir())
    mine = sorted(f"{stem}.{fmt}" for stem in STEMS for fmt in ("png", "svg"))
    assert sorted(set(files) - set(instrument_pngs(results))) == mine
    for name in files:
        data = (results / "plots" / name).read_bytes()
        assert len(data) > 5000, name
        assert data.startswith(b"\x89PNG") if name.endswith(".png") else b"<svg" in data[:2000]


def test_figures_are_byte_for_byte_reproducible(results, tmp_path):
    assert main(["plot", "--db", f"sqlite:///{results / 'overbench.db'}", "--out", str(tmp_path)]) == 0
    for p in (results / "plots").iterdir():
        assert (tmp_path / p.name).read_bytes() == p.read_bytes(), p.name


def test_leaderboard_embeds_exactly_the_drawn_pngs(results):
    md = (results / "leaderboard.md").read_text()
    links = re.findall(r"!\[[^\]]+\]\(([^)]+)\)", md)
    assert links == [f"plots/{stem}.png" for stem in STEMS] + [f"plots/{n}" for n in instrument_pngs(results)]
    assert all((results / link).is_file() for link in links)


def test_figures_have_titles_units_and_the_caption_of_the_band(results):
    svg = (results / "plots" / "learning_curves_HopperBulletEnv-v0.svg").read_text()
    assert svg.count("<path") > 10  # text is drawn as paths, so check the figure through matplotlib instead
    import matplotlib.pyplot as plt

    from bench.run.storage import Store

    frame = model.load(Store(f"sqlite:///{results / 'overbench.db'}"))[0].frame
    data = {a: sc for (e, a), sc in model.curves(frame).items() if e == "HopperBulletEnv-v0"}
    fig = plots.learning_curves("HopperBulletEnv-v0", data, "5")
    ax = fig.axes[0]
    assert ax.get_xlabel() == "environment steps" and "average return" in ax.get_ylabel()
    assert "± ½ std" in ax.get_title()
    assert [line.get_color() for line in ax.get_lines()] == [plots.color(a) for a in sorted(data)]
    plt.close(fig)


def test_colours_are_fixed_and_stable():
    """bench plot draws with the report's one colour map (bench.report.palette)."""
    from bench.report import instrument_plots, palette

    assert plots.color is palette.color and plots.COLORS is palette.COLORS is instrument_plots.DEFAULT_COLORS
    assert plots.color("ddpg") == "#0072B2" and plots.color("MMDDPG-8-avg") == "#D55E00"  # Okabe-Ito
    assert plots.color("td3-5-avg") == plots.color("td3-5-avg") in plots.FALLBACK
    assert len({plots.color(a) for a in plots.COLORS}) == len(plots.COLORS)
    assert instrument_plots._color_map(["ddpg", "redq"], {}) == {"ddpg": "#0072B2", "redq": palette.COLORS["redq"]}


def test_plot_without_database_is_bad_input(tmp_path, capsys):
    assert main(["plot", "--out", str(tmp_path / "plots")]) == 2
    assert "no database" in capsys.readouterr().err

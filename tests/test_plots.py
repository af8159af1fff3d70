"""Table 1 and the figures: the paper's Norm row, the analytic figures against scipy,
and every figure and table written from a small synthetic run set."""

from __future__ import annotations

import csv
import json
import math
import re
import shutil

import numpy as np
import pytest
from scipy import stats
from synthetic_runs import make_run_set, provenance, write_run, write_spec

from plots import analytic, data, make_figures, paper, table1, training
from policies import HEADS
from tgppo.sweep import DEFAULT_TIMESTEPS, RunSpec, passthrough_names
from tgppo.variants import LABELS, METHODS, method_label

# --------------------------------------------------------------------------- Table 1

TASKS = ["HalfCheetah", "Walker2d", "Ant", "Hopper", "Humanoid", "Swimmer", "Pusher", "Reacher"]
METHODS6 = ["Gaussian", "CAPG", "Beta", "Logit", "TGaussian", "SA-TGaussian"]


def _paper_norm(sigma_init):
    got = data.minmax_normalised_means(paper.means(sigma_init))
    return {m: round(v, 3) for m, (v, _) in got.items()}, {m: n for m, (_, n) in got.items()}


def test_norm_row_reproduces_paper_sigma_05():
    scores, n_tasks = _paper_norm(0.5)
    assert scores == paper.NORM[0.5]
    assert set(n_tasks.values()) == {8} and list(paper.TABLE1[0.5]) == TASKS


def test_norm_row_reproduces_paper_sigma_1():
    scores, _ = _paper_norm(1.0)
    assert "Beta" not in scores
    assert {m: v for m, v in scores.items() if m != "Gaussian"} == {
        m: v for m, v in paper.NORM[1.0].items() if m != "Gaussian"
    }
    # Gaussian comes out 0.37352, printed 0.374 against the paper's 0.373: the sum of
    # its 8 task terms is 0.0042 too high. The printed means are rounded (to the unit
    # for returns > 1000), and within that rounding one term alone, Hopper's
    # (1502 - 1432) / (1630 - 1432), moves by up to 0.007: the paper most likely
    # normalised its unrounded means.
    exact = data.minmax_normalised_means(paper.means(1.0))
    assert exact["Gaussian"][0] == pytest.approx(0.373, abs=6e-4)


def test_numbers_formatted_as_in_the_paper():
    pairs = {
        (5165, 173.2): "5165 ± 173.2",
        (77.23, 1.49): "77.23 ± 1.49",
        (-38.2, 2.5): "-38.20 ± 2.50",
        (-6.04, 0.92): "-6.04 ± 0.92",
        (1631, 26.55): "1631 ± 26.55",
        (2742, 926.3): "2742 ± 926.3",
    }
    for (m, s), text in pairs.items():
        assert f"{table1.fmt(m)} ± {table1.fmt(s)}" == text


def test_iqm_ci_is_stratified_and_brackets_the_point():
    rng = np.random.default_rng(0)
    a, b = rng.normal(0, 1, 10), rng.normal(5, 1, 10)
    point, lo, hi = data.iqm_ci([a, b], reps=2000)
    assert point == pytest.approx(stats.trim_mean(np.concatenate([a, b]), 0.25))
    assert lo < point < hi
    assert data.iqm_ci([np.ones(4)]) == (1.0, 1.0, 1.0)  # nothing to resample


def test_method_labels_cover_every_method():
    """A run's summary names its method; the labels are the methods', one each: every head's and GEntmax."""
    for m in METHODS.values():
        assert method_label({"policy": m.policy, "ent_coef": m.ent_coef}) == m.label
    assert list(LABELS) == [m.label for m in METHODS.values()] and len(set(LABELS)) == len(LABELS)
    assert set(LABELS) == {cls.label for cls in HEADS.values()} | {METHODS["gentmax"].label}


@pytest.fixture(scope="module")
def run_set(tmp_path_factory):
    return make_run_set(tmp_path_factory.mktemp("runs"))


def test_table1_from_runs_says_what_is_missing(run_set, tmp_path):
    # Take seed 3 of Hopper / CAPG away: the table must still come out and say so.

    runs_dir = shutil.copytree(run_set, tmp_path / "runs")
    shutil.rmtree(runs_dir / "Hopper-v4__capg__s3")
    assert table1.main([str(runs_dir), "--out", str(tmp_path / "out"), "--reps", "200"]) == 0
    md = (tmp_path / "out" / "table1.md").read_text()
    assert "Hopper / CAPG: 2 of 3 seeds (missing 3)" in md
    assert "Hopper-v4__gaussian__s9" in md  # the incomplete run is named, not used
    assert "| **Norm** |" in md and "Norm IQM" in md and "Final aBAR" in md
    assert "dog-walk" not in md.split("Tasks:")[0]  # high-dimensional tasks are Fig. 8's
    assert "sigma_init = 1.0" in md and "Beta: no runs" in md  # the sigma 1.0 block has no Beta
    # the synthetic runs' budget is not the one the paper is compared at: each block says so
    assert md.count("Not set beside the paper's Table 1: 2048 steps a run, not the 1000000") == 2
    tex = (tmp_path / "out" / "table1.tex").read_text()
    assert r"\textbf{" in tex and r"$\pm$" in tex
    rows = (tmp_path / "out" / "table1.csv").read_text().splitlines()
    assert rows[0].startswith("sigma_init,metric,task")
    assert any(",Norm," in r for r in rows)


def test_table1_gives_one_seed_no_spread(run_set, tmp_path):
    """A cell of one seed has its score and "(1 seed)", never a "± 0.00" or an interval [x, x] that
    would read as a measured zero; two seeds keep theirs."""
    runs_dir = shutil.copytree(run_set, tmp_path / "runs")
    for s in (2, 3):
        shutil.rmtree(runs_dir / f"Hopper-v4__capg__s{s}")
    shutil.rmtree(runs_dir / "Hopper-v4__beta__s3")
    assert table1.main([str(runs_dir), "--out", str(tmp_path / "out"), "--reps", "200"]) == 0
    runs, _ = data.load_runs([runs_dir])
    [block] = [b for b in table1.build_blocks(runs, "final_return", METHODS6, 200) if b.sigma_init == 0.5]
    one, two = block.cells[("Hopper", "CAPG")], block.cells[("Hopper", "Beta")]
    assert (one.scored, two.scored) == (1, 2) and two.se > 0 and two.iqm_low < two.iqm_high
    md = (tmp_path / "out" / "table1.md").read_text()
    hopper = [r.split(" | ") for r in md.splitlines() if r.startswith("| Hopper | ")]
    header = next(r for r in md.splitlines() if r.startswith("| sigma_init = 0.5 |")).split(" | ")
    capg, beta = header.index("CAPG"), header.index("Beta")
    mean_row, iqm_row = hopper[0], hopper[1]  # the return tables, mean then IQM
    assert mean_row[capg].strip("* ") == table1.fmt(one.mean) + " (1 seed)"
    assert iqm_row[capg].strip("* ") == table1.fmt(one.iqm) + " (1 seed)"
    assert mean_row[beta].strip("* ") == f"{table1.fmt(two.mean)} ± {table1.fmt(two.se)}"
    assert "[" in iqm_row[beta] and "±" not in mean_row[capg] and "[" not in iqm_row[capg]
    rows = list(csv.DictReader((tmp_path / "out" / "table1.csv").open()))
    capg_row = next(r for r in rows if r["task"] == "Hopper" and r["method"] == "CAPG")
    assert capg_row["n"] == "1" and capg_row["mean"] and capg_row["se"] == capg_row["iqm_low"] == ""  # NaN


def test_table1_cells_and_norm_iqm_without_a_spread_say_why():
    """A cell's spread is over the seeds with a score: 2 complete seeds, one unscored, say so; none
    scored prints "-"; a method with one score a task gets no Norm IQM interval, two seeds one."""
    nan = math.nan
    one_of_two = table1.Cell(np.array([5.0, nan]), [1, 2], 5.0, nan, 5.0, nan, nan, [])
    unscored = table1.Cell(np.array([nan]), [1], nan, nan, nan, nan, nan, [3])
    assert table1.fmt_mean_se(one_of_two, "final_return") == "5.00 (1 of 2 seeds scored)"
    assert table1.fmt_iqm(one_of_two, "final_return") == "5.00 (1 of 2 seeds scored)"
    assert table1.fmt_mean_se(unscored, "final_return") == "- (1 of 2 diverged)"
    assert table1.fmt_iqm(unscored, "final_return") == "- (1 of 2 diverged)"
    block = _block({"HalfCheetah": {"Gaussian": 0.0, "CAPG": 10.0}, "Hopper": {"Gaussian": 0.0, "CAPG": 4.0}})
    _, text, _ = table1.rows_of(block, "iqm", reps=100)
    assert text[-1][:3] == ["Norm IQM", "0.000 (1 seed a task)", "1.000 (1 seed a task)"]
    v = np.array([8.0, 12.0])
    block.cells[("HalfCheetah", "CAPG")] = table1.Cell(v, [1, 2], 10.0, 2.0, 10.0, 8.0, 12.0, [])
    point, low, high = block.norm_iqm(reps=100)["CAPG"]
    assert low < point < high and "[" in table1.rows_of(block, "iqm", reps=100)[1][-1][2]


def test_table1_from_runs_beside_the_paper(run_set, tmp_path, monkeypatch):
    monkeypatch.setattr(paper, "TOTAL_TIMESTEPS", 2048)  # the synthetic runs' budget
    assert table1.main([str(run_set), "--out", str(tmp_path / "out"), "--reps", "200"]) == 0
    md = (tmp_path / "out" / "table1.md").read_text()
    beside = [part.split("\n\n## ")[0] for part in md.split("beside the paper's Table 1")[1:]]
    assert len(beside) == 2 and all("| HalfCheetah |" in p and "| Hopper |" in p for p in beside)
    assert "dog-walk" not in "".join(beside) and "| Beta |" not in beside[1]  # sigma 1.0: no Beta column
    assert "Not set beside" not in md


def test_table1_norm_row_from_runs_matches_cell_means(run_set, tmp_path):
    runs, _ = data.load_runs([run_set])
    [block] = [b for b in table1.build_blocks(runs, "final_return", METHODS6, 100) if b.sigma_init == 0.5]
    means = block.means()
    assert data.minmax_normalised_means(means) == block.norm()
    assert set(means) == {"HalfCheetah", "Hopper", "dog-walk"}


def _block(means, sigma_init=0.5, envs=None, methods=METHODS6, **kw):
    """A Table 1 block whose cells have these means: {row: {method: mean}}."""
    cells = {
        (t, m): table1.Cell(np.array([v]), [1], v, 0.0, v, v, v, [])
        for t, row in means.items()
        for m, v in row.items()
    }
    envs = {t: [(envs or {}).get(t, f"{t}-v4")] for t in means}
    kw.setdefault("total_timesteps", paper.TOTAL_TIMESTEPS)
    return table1.Block(sigma_init, "final_return", list(means), list(methods), cells, envs, **kw)


def test_iqm_table_bolds_the_best_iqm_and_the_mean_table_the_best_mean():
    """One outlying seed lifts A's mean above B's but not its IQM: each table bolds its own statistic."""
    block = _block({"HalfCheetah": {"Gaussian": 0.0, "CAPG": 0.0}}, methods=["Gaussian", "CAPG"])
    for m, v in (("Gaussian", np.array([0.0, 10.0, 10.0, 1000.0])), ("CAPG", np.full(4, 50.0))):
        block.cells[("HalfCheetah", m)] = table1.Cell(
            v, [1, 2, 3, 4], v.mean(), 0.0, data.iqm(v), v.min(), v.max(), []
        )
    gaussian = block.cells[("HalfCheetah", "Gaussian")]
    assert gaussian.mean > 50.0 > gaussian.iqm
    for kind, bold_method in (("mean", "Gaussian"), ("iqm", "CAPG")):
        header, _, bold = table1.rows_of(block, kind, reps=100)
        assert [m for m, b in zip(header[1:], bold[0][1:]) if b] == [bold_method]


def test_paper_table_as_printed():
    """Each row's largest mean is the method the paper prints in bold, and the budget it is compared at
    is the presets' (the paper states none)."""
    bold = {
        0.5: ["SA-TGaussian", "SA-TGaussian", "TGaussian", "TGaussian", "Beta", "CAPG", "Gaussian", "TGaussian"],
        1.0: ["TGaussian", "SA-TGaussian", "SA-TGaussian", "CAPG", "Logit", "SA-TGaussian", "SA-TGaussian",
              "TGaussian"],
    }  # fmt: skip
    for sigma, methods in bold.items():
        means = paper.means(sigma)
        assert [max(means[t], key=means[t].get) for t in TASKS] == methods
        assert all(se > 0 for row in paper.TABLE1[sigma].values() for _, se in row.values())
    assert paper.TOTAL_TIMESTEPS == DEFAULT_TIMESTEPS


def test_beside_the_paper_its_own_means_agree_in_every_task():
    for sigma in (0.5, 1.0):
        methods = list(paper.NORM[sigma])
        a = table1.agreement(_block(paper.means(sigma), sigma, methods=methods))
        assert a.tasks == TASKS and a.methods == methods
        for t in TASKS:
            ours, theirs = a.best(t)
            assert ours == theirs == max(paper.means(sigma)[t], key=paper.means(sigma)[t].get)
            assert a.rank_correlation(t) == pytest.approx(1.0)
        ours, theirs = a.norms()
        assert ours == theirs == data.minmax_normalised_means(paper.means(sigma))
    md = "\n".join(table1.agreement_lines(_block(paper.means(0.5))))
    assert "Same best method on 8 of 8 tasks; mean rank correlation 1.00 over 8 tasks." in md
    assert "| HalfCheetah | 5165 / 5165 | 5399 / 5399 |" in md
    assert "| Norm, these cells | 0.609 / 0.609 | 0.679 / 0.679 |" in md


def test_beside_the_paper_rank_correlation_and_best_by_hand():
    half = dict(paper.means(0.5)["HalfCheetah"])  # SA-TG > CAPG > TG > Logit > Gaussian > Beta
    swapped = {**half, "TGaussian": half["Logit"], "Logit": half["TGaussian"]}
    ascending = sorted(half.values())
    reversed_ = {m: ascending[-1 - ascending.index(v)] for m, v in half.items()}  # the best gets the worst's
    a = table1.agreement(_block({"HalfCheetah": swapped, "Walker2d": {"Gaussian": 2764, "CAPG": 3043}}))
    # Spearman's rho = 1 - 6 sum d^2 / (n (n^2 - 1)): two neighbours swapped, d^2 = 1 + 1, n = 6
    assert a.rank_correlation("HalfCheetah") == pytest.approx(1 - 6 * 2 / (6 * 35))
    assert math.isnan(a.rank_correlation("Walker2d"))  # two methods rank nothing
    # the paper's best among the methods both have: Gaussian 3153 beats CAPG 2871 on Walker2d
    assert a.best("Walker2d") == ("CAPG", "Gaussian") and a.theirs["Walker2d"] == {
        "Gaussian": 3153,
        "CAPG": 2871,
    }
    ours, theirs = a.norms()  # Walker2d: ours CAPG 1, Gaussian 0; the paper's the other way round
    hc = {m: (v - 4749) / (5554 - 4749) for m, v in half.items()}
    assert theirs["Gaussian"] == (pytest.approx((hc["Gaussian"] + 1) / 2), 2)
    assert theirs["Beta"] == (pytest.approx(0.0), 1) and ours["CAPG"] == (
        pytest.approx((hc["CAPG"] + 1) / 2),
        2,
    )
    assert table1.agreement(_block({"HalfCheetah": reversed_})).rank_correlation(
        "HalfCheetah"
    ) == pytest.approx(-1)
    md = "\n".join(
        table1.agreement_lines(_block({"HalfCheetah": swapped, "Walker2d": {"Gaussian": 1, "CAPG": 2}}))
    )
    assert "| Walker2d | 1.00 / 3153 | 2.00 / 2871 | - / 2622 |" in md and "| CAPG / Gaussian | - |" in md
    assert "Same best method on 1 of 2 tasks; mean rank correlation 0.94 over 1 task." in md


def test_beside_the_paper_at_sigma_1_and_with_short_cells():
    md = "\n".join(table1.agreement_lines(_block(paper.means(1.0), 1.0, methods=list(paper.NORM[1.0]))))
    assert "| HalfCheetah | 1631 / 1631 | 2454 / 2454 | 3665 / 3665 |" in md
    assert "| Norm, the paper's 8 tasks | 0.373 | 0.604 | 0.549 | 0.435 | 0.812 |" in md
    block = _block(
        {"HalfCheetah": paper.means(0.5)["HalfCheetah"], "Hopper": {"Gaussian": 1000.0, "CAPG": 900.0}}
    )
    seeds = list(range(1, 11))
    for (t, m), c in block.cells.items():
        c.seeds = {("HalfCheetah", "Beta"): seeds[:7], ("HalfCheetah", "CAPG"): seeds[:1]}.get((t, m), seeds)
        c.values = np.full(len(c.seeds), float(c.mean))
    nan = math.nan
    block.cells[("Hopper", "Beta")] = table1.Cell(
        np.array([]), [], nan, nan, nan, nan, nan, seeds
    )  # all diverged
    block.cells[("Hopper", "CAPG")].seeds, block.cells[("Hopper", "CAPG")].diverged = seeds[:9], [10]
    block.cells[("Hopper", "CAPG")].values = np.full(9, 900.0)
    block.cells[("HalfCheetah", "Logit")].values[2:] = nan  # 10 complete, 2 scored
    a = table1.agreement(block)
    assert "Beta" not in a.ours["Hopper"] and a.best("Hopper") == ("Gaussian", "CAPG")
    md = "\n".join(table1.agreement_lines(block))
    assert "| 4749 (7 seeds) / 4749 |" in md
    assert "| 5399 (1 seed) / 5399 |" in md
    assert "| Hopper | 1000 / 1705 | 900.0 (1 of 10 diverged) / 1723 | - / 1448 |" in md
    assert f"| {table1.fmt(paper.means(0.5)['HalfCheetah']['Logit'])} (2 of 10 seeds scored) / " in md


def test_beside_the_paper_only_what_it_has():
    """The paper has v4 tasks, sigma_init 0.5 and 1.0 (no Beta at 1.0) and the default settings only."""
    both = {"HalfCheetah": paper.means(0.5)["HalfCheetah"], "Pusher-v5": {"Gaussian": -30.0, "CAPG": -31.0}}
    a = table1.agreement(_block(both, envs={"Pusher-v5": "Pusher-v5"}))
    assert a.tasks == ["HalfCheetah"]  # v5 simulates otherwise than the paper's v4
    a = table1.agreement(_block({"HalfCheetah": paper.means(0.5)["HalfCheetah"]}, 1.0))
    assert "Beta" not in a.methods and "Beta" not in a.ours["HalfCheetah"]
    assert table1.agreement(_block({"HalfCheetah": {"Gaussian": 1.0, "CAPG": 2.0}}, 0.3)) is None
    assert table1.agreement(_block({"HalfCheetah": {"Gaussian": 1.0}}, settings=("num-steps128",))) is None
    abar = _block({"HalfCheetah": {"Gaussian": 0.2}})
    abar.metric = "final_abar"
    assert table1.agreement(abar) is None and table1.agreement_lines(abar) == []
    assert (
        table1.agreement_lines(
            _block({"dog-walk": {"Gaussian": 1.0}}, envs={"dog-walk": "dm_control/dog-walk-v0"})
        )
        == []
    )
    # Pusher-v4 named by its env id beside Pusher-v5: the v4 row is the paper's Pusher
    two = _block({"Pusher-v4": {"Gaussian": -30.0, "CAPG": -31.0}, "Pusher-v5": {"Gaussian": -30.0}},
                 envs={"Pusher-v4": "Pusher-v4", "Pusher-v5": "Pusher-v5"})  # fmt: skip
    assert "| Pusher-v4 | -30.00 / -38.20 | -31.00 / -42.34 |" in "\n".join(table1.agreement_lines(two))
    reduced = _block({"HalfCheetah": paper.means(0.5)["HalfCheetah"]}, total_timesteps=300_000)
    assert table1.agreement(reduced) is None
    why = "300000 steps a run, not the 1000000 (CleanRL's default, taken as the paper's) it is compared at"
    assert table1.agreement_lines(reduced) == [f"Not set beside the paper's Table 1: {why}.", ""]


# --------------------------------------------------------------------------- analytic figures


def test_fig1_clipped_gaussian_boundary_bins_hold_the_clipped_tails():
    for p in analytic.fig1_data(sigma=0.5, bins=20):
        mu, s, e = p["mu"], p["sigma"], p["edges"]
        assert p["mass"].sum() == pytest.approx(1.0, abs=1e-12)
        if p["method"] == "Gaussian":
            assert p["point_low"] == pytest.approx(stats.norm.cdf((-1 - mu) / s), abs=1e-12)
            assert p["point_high"] == pytest.approx(stats.norm.sf((1 - mu) / s), abs=1e-12)
            # The boundary bin = its own density mass + everything clipped onto the bound.
            assert p["mass"][0] == pytest.approx(stats.norm.cdf((e[1] - mu) / s), abs=1e-12)
            assert p["mass"][-1] == pytest.approx(stats.norm.sf((e[-2] - mu) / s), abs=1e-12)
            np.testing.assert_allclose(p["pdf"], stats.norm.pdf(p["x"], mu, s), atol=1e-12)
        else:
            tn = stats.truncnorm((-1 - mu) / s, (1 - mu) / s, loc=mu, scale=s)
            assert p["point_low"] == p["point_high"] == 0
            np.testing.assert_allclose(p["mass"], np.diff(tn.cdf(e)), atol=1e-10)
            np.testing.assert_allclose(p["pdf"], tn.pdf(p["x"]), atol=1e-9)
    # Fig. 1's point: at mu = u the Gaussian puts half its mass on the bound.
    at_u = next(p for p in analytic.fig1_data() if p["mu"] == 1 and p["method"] == "Gaussian")
    assert at_u["point_high"] == pytest.approx(0.5)


def _ref_d(mu, k, d_min):
    """Eq. 8 written out independently (with |mu - c| as Fig. 3's symmetric curves show)."""
    low, high = -1.0, 1.0
    h, c = (high - low) / 2, (high + low) / 2
    return np.abs(h**k - np.abs(mu - c) ** k) ** (1 / k) / h * (1 - d_min) + d_min


def test_fig2_boundary_rates_against_scipy():
    d = analytic.fig2_data(mu_gauss=3.0, mu_trunc=0.95, sigma=0.5)
    g = d["gaussian"]
    assert g["bar"] == pytest.approx(stats.norm.cdf(-0.99, 3, 0.5) + stats.norm.sf(0.99, 3, 0.5))
    assert g["point_high"] == pytest.approx(stats.norm.sf(1, 3, 0.5))
    for key, sigma in (("plain", 0.5), ("adjusted", 0.5 * _ref_d(0.95, 2, 0.01))):
        tn = stats.truncnorm((-1 - 0.95) / sigma, (1 - 0.95) / sigma, loc=0.95, scale=sigma)
        assert d[key]["sigma"] == pytest.approx(sigma)
        assert d[key]["bar"] == pytest.approx(tn.cdf(-0.99) + tn.sf(0.99), rel=1e-9)
        np.testing.assert_allclose(d[key]["pdf"], tn.pdf(d[key]["x"]), rtol=1e-9)
    # The scale-adjusted policy is more decisive on the bound than the plain one.
    assert d["adjusted"]["bar"] > d["plain"]["bar"]


def test_fig3_discount_against_eq8():
    d = analytic.fig3_data()
    for k, y in d["by_k"].items():
        np.testing.assert_allclose(y, _ref_d(d["mu"], k, 0.01), atol=1e-12)
    for dm, y in d["by_d_min"].items():
        np.testing.assert_allclose(y, _ref_d(d["mu"], 2, dm), atol=1e-12)
        assert y[0] == pytest.approx(dm) and y[len(y) // 2] == pytest.approx(1.0)


def test_fig4_adjusted_densities_against_scipy():
    d = analytic.fig4_data(sigma=0.5)
    for c in d["curves"]:
        mu = c["mu"]
        assert c["sigma_adj"] == pytest.approx(0.5 * _ref_d(mu, 2, 0.01))
        for key, s in (("plain", 0.5), ("adjusted", c["sigma_adj"])):
            tn = stats.truncnorm((-1 - mu) / s, (1 - mu) / s, loc=mu, scale=s)
            np.testing.assert_allclose(c[key], tn.pdf(d["x"]), rtol=1e-8)
    np.testing.assert_allclose(d["d"], _ref_d(d["x"], 2, 0.01), atol=1e-12)


# --------------------------------------------------------------------------- every figure


@pytest.mark.parametrize("name", list(make_figures.FIGURES))
def test_every_figure_writes_png_and_pdf(name, run_set, tmp_path):
    written = make_figures.make([name], [run_set], tmp_path, log=lambda *_: None)[name]
    assert {p.suffix for p in written} == {".png", ".pdf"}
    assert all(p.stat().st_size > 1000 for p in written)


def test_run_figures_skip_when_their_runs_are_absent(tmp_path):
    notes = []
    assert training.fig9([], tmp_path, log=notes.append) == []
    assert notes and "skipped" in notes[0]


def test_seed_curves_mean_and_se():
    class R:  # two seeds, constant 1 and 3 over the same steps
        def __init__(self, v):
            self.episodes = {"global_step": np.array([10.0, 50, 100]), "return": np.full(3, v)}

    x, mean, se = data.seed_curves([R(1.0), R(3.0)], "episodes", "return", bins=5)
    np.testing.assert_allclose(mean, 2.0)
    np.testing.assert_allclose(se, 1.0)  # std(ddof=1) sqrt(2) / sqrt(2)
    assert x[0] > 0 and x[-1] < 100


def test_iqm_ci_with_a_single_run_task():
    """A task with one run (missing seeds) enters every replicate unchanged instead of failing."""
    import numpy as np

    from plots.data import iqm_ci

    point, lo, hi = iqm_ci([np.array([1.0, 2.0, 3.0]), np.array([5.0]), np.array([2.0, 8.0])], reps=500)
    assert lo <= point <= hi and lo < hi
    # the single-run stratum is constant: with it alone varying nothing, the CI collapses
    assert iqm_ci([np.array([4.0]), np.array([7.0])], reps=500) == (5.5, 5.5, 5.5)


# --------------------------------------------------------------------------- damaged and diverged runs


def _table(runs_dir, tmp_path, *args):
    notes = []
    runs, incomplete = data.load_runs([runs_dir], log=notes.append)
    out = tmp_path / "out"
    table1.write_tables(runs, incomplete, out, METHODS6, 100, *args)
    return notes, (out / "table1.md").read_text(), (out / "table1.csv").read_text()


def test_table1_says_which_environments_and_commits_its_runs_come_from(run_set, tmp_path):
    runs_dir = shutil.copytree(run_set, tmp_path / "runs")
    _, md, _ = _table(runs_dir, tmp_path)
    assert "Environment: not recorded" in md and "Commit: not recorded" in md  # the synthetic runs'
    prov = {"python": "3.11.7", "packages": {"torch": "2.13.0", "mujoco": "2.3.7"}, "commit": "a" * 40,
            "dirty": False}  # fmt: skip
    for i, summary_path in enumerate(sorted(runs_dir.glob("*/summary.json"))):
        s = json.loads(summary_path.read_text())
        # a quarter of the runs from another environment (one mujoco major: no cell is refused), on
        # a machine whose cpu and blas the provenance records
        newer = {**prov, "packages": {**prov["packages"], "mujoco": "2.3.8"}, "dirty": True,
                 "cpu": "AMD EPYC 7B13", "blas": "openblas 0.3.27"}  # fmt: skip
        s["provenance"] = newer if i % 4 == 0 else prov
        summary_path.write_text(json.dumps(s))
    _, md, _ = _table(runs_dir, tmp_path)
    assert "Runs from 2 environments:" in md and "Runs from 2 commits:" in md
    lines = [line for line in md.splitlines() if line.startswith("- Python 3.11.7")]
    assert [line.split("mujoco ")[1].split(" ")[0] for line in lines] == ["2.3.7", "2.3.8,"]  # most first
    assert lines[1].startswith(
        "- Python 3.11.7, torch 2.13.0, mujoco 2.3.8, cpu AMD EPYC 7B13, blas openblas"
    )
    assert "cpu" not in lines[0]
    counts = [int(line.split("(")[-1].split()[0]) for line in lines]
    assert sum(counts) <= len(list(runs_dir.glob("*/summary.json"))) and counts[0] > counts[1] > 0
    assert f"- {'a' * 12} with uncommitted changes (" in md


def test_runs_of_methods_outside_table1_change_nothing_in_it_not_even_its_run_counts(run_set, tmp_path):
    """The full grid's directory holds tier 2's GEntmax and GBounds beside Table 1's six heads: the
    table's provenance lines count the runs in its cells, not every run it was given."""
    runs_dir = shutil.copytree(run_set, tmp_path / "runs")
    for summary_path in runs_dir.glob("*/summary.json"):
        summary = json.loads(summary_path.read_text())
        summary_path.write_text(json.dumps({**summary, "provenance": provenance()}))

    def table(out):
        assert table1.main([str(runs_dir), "--out", str(out), "--reps", "200"]) == 0
        return {name: (out / name).read_text() for name in ("table1.md", "table1.csv", "table1.tex")}

    tables = [table(tmp_path / "with")]
    bias = [*runs_dir.glob("*__gentmax__*"), *runs_dir.glob("*__gbounds__*")]
    assert bias
    for d in bias:
        shutil.rmtree(d)
    tables.append(table(tmp_path / "without"))
    assert tables[0] == tables[1]
    table_runs = [d for d in runs_dir.iterdir() if (d / "summary.json").is_file()]
    counted = re.search(r"Commit: a{12} \(all (\d+) runs\)", tables[0]["table1.md"])
    assert counted and 0 < int(counted[1]) <= len(table_runs)


def test_a_second_copy_of_a_run_is_counted_once_and_named(run_set, tmp_path):
    runs_dir = shutil.copytree(run_set, tmp_path / "runs")
    original = runs_dir / "Hopper-v4__capg__s1"
    shutil.copytree(original, runs_dir / "old" / original.name)  # a backup copy
    shutil.copytree(original, runs_dir / "aside" / f"{original.name}.20260101-000000")  # the sweep's
    notes, md, csv_text = _table(runs_dir, tmp_path)
    [dup] = [n for n in notes if "copies" in n]
    backup = runs_dir / "old" / original.name
    assert (
        f"2 copies of Hopper-v4 CAPG sigma_init 0.5, 2048 steps seed 1: using {original}, not {backup}" in dup
    )
    assert ",Hopper,Hopper-v4,CAPG,3,1 2 3," in csv_text  # not n = 4, seeds "1 1 2 3"
    assert "aside" not in " ".join(notes) + md


def test_malformed_summaries_are_named_and_left_out(run_set, tmp_path):
    runs_dir = shutil.copytree(run_set, tmp_path / "runs")
    bad = {
        "Hopper-v4__capg__s1": "[1, 2]",
        "Hopper-v4__capg__s2": '{"status": "complete", "total_timesteps": 8192}',
        "Hopper-v4__capg__s3": "{not json",
    }
    for name, text in bad.items():
        (runs_dir / name / "summary.json").write_text(text)
    summary = runs_dir / "Hopper-v4__beta__s1" / "summary.json"
    s = json.loads(summary.read_text())
    del s["final_return"]
    summary.write_text(json.dumps(s))
    notes, md, _ = _table(runs_dir, tmp_path)
    for name, why in zip(bad, ["holds a list", "lacks (or mistypes) env", "unreadable summary.json"]):
        assert any(str(runs_dir / name) in n and why in n for n in notes), (name, notes)
    assert f"{runs_dir / 'Hopper-v4__beta__s1'} (no final_return)" in md  # listed, not a silent gap
    assert "Hopper / CAPG: no runs" in md and "Hopper / Beta: 2 of 3 seeds (missing 1)" in md
    figure_notes = []
    make_figures.make(["fig7"], [runs_dir], tmp_path / "figs", log=figure_notes.append)  # no TypeError
    assert any("Hopper-v4__beta__s1 (no final_return)" in n for n in figure_notes)


def test_diverged_runs_are_shown_in_table1_and_missing_seeds_are_listed(run_set, tmp_path):
    runs_dir = shutil.copytree(run_set, tmp_path / "runs")
    summary = runs_dir / "HalfCheetah-v4__gaussian__s2" / "summary.json"
    s = json.loads(summary.read_text())
    summary.write_text(json.dumps({**s, "status": "diverged", "final_return": None}))
    _, md, csv_text = _table(runs_dir, tmp_path, [1, 2, 3, 4])
    row = next(line for line in md.splitlines() if line.startswith("| HalfCheetah |"))
    assert "(1 of 3 diverged)" in row.split("|")[2]  # the Gaussian column
    assert ",HalfCheetah,HalfCheetah-v4,Gaussian,2,1 3,2," in csv_text
    assert "HalfCheetah-v4__gaussian__s2" not in md.split("# Table 1")[1].split("##")[0]  # not "left out"
    # Asked for seeds 1-4: every cell lacks seed 4, and says so; the diverged seed is not missing.
    assert "HalfCheetah / Gaussian: 3 of 4 seeds (missing 4)" in md
    assert "Hopper / CAPG: 3 of 4 seeds (missing 4)" in md


def test_malformed_csv_rows_and_non_finite_or_empty_files_are_reported(tmp_path):
    run = write_run(tmp_path / "r", "Hopper-v4", "gaussian", 1)
    episodes = run / "episodes.csv"
    rows = episodes.read_text().splitlines()
    episodes.write_text("\n".join([*rows[:3], "9000,abc,32,0.1", "9100,nan,32,0.1", *rows[3:]]) + "\n")
    notes = []
    [r], _ = data.load_runs([tmp_path], log=notes.append)
    returns = r.episodes["return"]
    assert returns.size == len(rows) - 1 + 1  # every good row and the NaN one; the "abc" row alone is out
    assert any(f"{episodes}: left out 1 malformed row(s): line 4 (could not" in n for n in notes), notes
    assert any(f"{episodes}: 1 non-finite value(s) in column return" in n for n in notes), notes
    (run / "updates.csv").write_text("global_step,aBAR_rollout\n")
    assert r.updates == {} and any(f"{run / 'updates.csv'}: no rows" in n for n in notes)


@pytest.mark.parametrize("suffix", [".xz", ".gz"])
def test_a_runs_packed_csvs_read_as_the_plain_ones(tmp_path, suffix):
    """The committed full grid keeps episodes.csv and updates.csv compressed (results/ stays small: .xz,
    .gz before): the plots read them as the plain files, and refuse a run that holds a CSV in two forms."""
    import gzip
    import lzma

    plain = write_run(tmp_path / "plain" / "r", "Hopper-v4", "gaussian", 1)
    packed = tmp_path / "packed" / "r"
    shutil.copytree(plain, packed)
    for name in ("episodes.csv", "updates.csv"):
        with (
            open(packed / name, "rb") as f,
            {".xz": lzma, ".gz": gzip}[suffix].open(packed / f"{name}{suffix}", "wb") as g,
        ):
            g.write(f.read())
        (packed / name).unlink()
    [a], _ = data.load_runs([tmp_path / "plain"])
    [b], _ = data.load_runs([tmp_path / "packed"])
    for source in ("episodes", "updates"):
        x, y = getattr(a, source), getattr(b, source)
        assert x.keys() == y.keys() and len(x["global_step"]) > 1
        for key in x:
            np.testing.assert_array_equal(x[key], y[key])
    (packed / "episodes.csv").write_text("global_step,return,length,aBAR\n1,5,1,0\n")
    [c], _ = data.load_runs([tmp_path / "packed"])
    with pytest.raises(
        data.TwoForms, match=f"holds episodes.csv in 2 forms, episodes.csv, episodes.csv{suffix}"
    ):
        _ = c.episodes


# --------------------------------------------------------------------------- a run's identity


def _spec(env="HalfCheetah-v4", method="gaussian", seed=1, total_timesteps=300_000, extra=(), sigma_init=0.5,
          **hyperparameters):  # fmt: skip
    return RunSpec(env, method, seed, sigma_init, total_timesteps, extra, hyperparameters)


def _csv_rows(path):
    import csv

    return list(csv.DictReader(open(path, newline="")))


def _finals(runs_dir, pattern):
    return [
        json.loads(p.read_text())["final_return"] for p in sorted(runs_dir.glob(f"{pattern}/summary.json"))
    ]


def test_a_logdir_of_two_budgets_is_refused_and_its_budgets_are_chosen_apart(tmp_path, capsys):
    """Three 300k seeds and five 1M seeds (seed 1 at both): never one cell, nor one seed's copies."""
    runs_dir = tmp_path / "runs"
    for method in ("gaussian", "capg"):
        for seed in (1, 2, 3):
            write_spec(runs_dir, _spec(method=method, seed=seed), base_return=1000.0)
        for seed in (1, 2, 3, 4, 5):
            write_spec(
                runs_dir,
                _spec(method=method, seed=seed, total_timesteps=DEFAULT_TIMESTEPS),
                base_return=3000.0,
            )
    out = tmp_path / "out"
    assert table1.main([str(runs_dir), "--out", str(out), "--reps", "100"]) == 2
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith(
        "error: the runs mix 2 budgets, total_timesteps 300000 (6 runs), 1000000 (10 runs)"
    )
    assert line.endswith("choose one with --total-timesteps N")
    assert not out.exists()  # a refused table writes nothing

    for budget, seeds, pattern in (
        (300_000, "1 2 3", "*gaussian_T300000__s*"),
        (DEFAULT_TIMESTEPS, "1 2 3 4 5", "*gaussian__s*"),
    ):
        assert (
            table1.main([str(runs_dir), "--out", str(out), "--reps", "100", "--total-timesteps", str(budget)])
            == 0
        )
        [gauss] = [
            r
            for r in _csv_rows(out / "table1.csv")
            if (r["task"], r["method"], r["metric"]) == ("HalfCheetah", "Gaussian", "final_return")
        ]
        assert (gauss["n"], gauss["seeds"], gauss["total_timesteps"]) == (
            str(len(seeds.split())),
            seeds,
            str(budget),
        )
        assert float(gauss["mean"]) == pytest.approx(np.mean(_finals(runs_dir, pattern)))
        assert f"Budget: {budget} steps a run" in (out / "table1.md").read_text()
    capsys.readouterr()

    # the figures: refused as well, drawn from one budget when it is chosen
    figs = tmp_path / "figs"
    assert make_figures.main([str(runs_dir), "--out", str(figs), "--only", "fig7"]) == 2
    assert "fig7_learning_curves: the runs mix 2 budgets" in capsys.readouterr().err
    args = [str(runs_dir), "--out", str(figs), "--only", "fig7", "--total-timesteps", "300000"]
    assert make_figures.main(args) == 0
    assert (figs / "fig7_learning_curves.png").stat().st_size > 1000


def test_a_budgets_refusal_names_the_directories_that_separate_them(tmp_path, capsys):
    for seed in (1, 2):
        write_spec(tmp_path / "short", _spec(seed=seed))
        write_spec(tmp_path / "long" / "runs", _spec(seed=seed, total_timesteps=DEFAULT_TIMESTEPS))
    assert table1.main([str(tmp_path), "--out", str(tmp_path / "out"), "--reps", "100"]) == 2
    err = capsys.readouterr().err
    assert (
        f"300000 (2 runs, in {tmp_path / 'short'}), 1000000 (2 runs, in {tmp_path / 'long' / 'runs'})" in err
    )
    assert f"or give one directory ({tmp_path / 'short'} or {tmp_path / 'long' / 'runs'})" in err


def test_env_versions_are_rows_and_panels_of_their_own(tmp_path):
    runs_dir = tmp_path / "runs"
    for env, base in (("Pusher-v4", -30.0), ("Pusher-v5", -60.0)):
        for method in ("gaussian", "capg"):
            for seed in (1, 2, 3):
                write_spec(runs_dir, _spec(env=env, method=method, seed=seed), base_return=base)
    write_spec(runs_dir, _spec(env="Hopper-v4"))
    notes, md, _ = _table(runs_dir, tmp_path)
    rows = [line.split(" |")[0] for line in md.splitlines() if line.startswith("| ")]
    assert rows[1:4] == ["| Hopper", "| Pusher-v4", "| Pusher-v5"]  # paper order, then the version
    assert "| Pusher |" not in md and "Tasks: Hopper-v4, Pusher-v4, Pusher-v5." in md
    cells = {(r["task"], r["env"], r["method"]): r for r in _csv_rows(tmp_path / "out" / "table1.csv")
             if r["metric"] == "final_return"}  # fmt: skip
    for env in ("Pusher-v4", "Pusher-v5"):
        cell = cells[(env, env, "Gaussian")]
        assert cell["n"] == "3"
        assert float(cell["mean"]) == pytest.approx(np.mean(_finals(runs_dir, f"{env}__gaussian_*")))
    runs, _ = data.load_runs([runs_dir], log=notes.append)
    assert [title for _, title in training.panels(runs, "fig7")] == ["Hopper", "Pusher-v4", "Pusher-v5"]
    assert training.fig7(runs, tmp_path / "figs", log=notes.append)

    # one version alone is the task's plain name
    for p in runs_dir.glob("Pusher-v5__*"):
        shutil.rmtree(p)
    _, md, _ = _table(runs_dir, tmp_path)
    assert "| Pusher |" in md and "Pusher-v4 |" not in md and "Tasks: Hopper-v4, Pusher-v4." in md


@pytest.mark.parametrize(
    "spec",
    [
        _spec(extra=("--num-steps", "128")),
        _spec(total_timesteps=DEFAULT_TIMESTEPS, extra=("--num-steps=128", "--gae-lambda", "0.9")),
        _spec(
            method="sa-tgaussian", sigma_init=1.0, k=3.0, d_min=0.1, extra=("--norm-adv", "--k-steps", "2")
        ),
        _spec(method="gentmax", sigma_init=1.0),
        _spec(method="logit", k=3.0),  # logit ignores k: the name has no k part
    ],
    ids=lambda s: s.run_id,
)
def test_trainer_settings_are_read_back_from_the_sweeps_run_name(spec, tmp_path):
    write_spec(tmp_path, spec)
    [run], _ = data.load_runs([tmp_path])
    assert run.settings == passthrough_names(list(spec.extra))


def test_runs_with_passthrough_settings_are_a_variant_of_their_own(tmp_path):
    runs_dir = tmp_path / "runs"
    for seed in (1, 2, 3):
        for method in ("gaussian", "capg"):
            write_spec(runs_dir, _spec(method=method, seed=seed), base_return=1000.0)
        write_spec(runs_dir, _spec(seed=seed, extra=("--num-steps", "128")), base_return=100.0)
    _, md, _ = _table(runs_dir, tmp_path)
    assert "## Final return, sigma_init = 0.5: mean" in md
    assert "## Final return, sigma_init = 0.5, num-steps128: mean" in md
    plain, passed = (
        [r for r in _csv_rows(tmp_path / "out" / "table1.csv")
         if r["metric"] == "final_return" and r["method"] == "Gaussian" and r["task"] != "Norm"
         and r["settings"] == settings]
        for settings in ("", "num-steps128")
    )  # fmt: skip
    assert [r["n"] for r in plain + passed] == ["3", "3"]
    assert float(plain[0]["mean"]) == pytest.approx(np.mean(_finals(runs_dir, "*gaussian_T300000__s*")))
    assert float(passed[0]["mean"]) == pytest.approx(np.mean(_finals(runs_dir, "*num-steps128__s*")))
    tex = (tmp_path / "out" / "table1.tex").read_text()
    assert r"$\sigma_{init} = 0.5$, num-steps128 & Gaussian" in tex
    runs, _ = data.load_runs([runs_dir])
    panels = training.panels(training.main_runs(runs, METHODS6, 0.5, highdim=False), "fig7")
    assert [title for _, title in panels] == ["HalfCheetah", "HalfCheetah (num-steps128)"]


def test_a_cell_mixing_mujoco_major_versions_is_refused(tmp_path, capsys):
    runs_dir = tmp_path / "runs"
    for seed, mujoco in ((1, "2.3.7"), (2, "2.3.7"), (3, "3.1.6")):
        write_spec(runs_dir, _spec(seed=seed), provenance=provenance(mujoco, cpu=f"cpu {seed}"))
        write_spec(
            runs_dir, _spec(method="capg", seed=seed), provenance=provenance("2.3.7", blas=f"blas {seed}")
        )
    assert table1.main([str(runs_dir), "--out", str(tmp_path / "out"), "--reps", "100"]) == 2
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith(
        "error: Table 1's cell HalfCheetah / Gaussian (sigma_init 0.5) mixes runs of mujoco"
    )
    assert "2.3.7 (2 runs), 3.1.6 (1 run)" in line
    assert make_figures.main([str(runs_dir), "--out", str(tmp_path / "figs"), "--only", "fig7"]) == 2
    assert "fig7_learning_curves: HalfCheetah / Gaussian mixes runs of mujoco" in capsys.readouterr().err
    # another minor version, other cpus and blas: one cell, the environments listed
    s = json.loads((runs_dir / "HalfCheetah-v4__gaussian_T300000__s3" / "summary.json").read_text())
    s["provenance"]["packages"]["mujoco"] = "2.3.8"
    (runs_dir / "HalfCheetah-v4__gaussian_T300000__s3" / "summary.json").write_text(json.dumps(s))
    assert table1.main([str(runs_dir), "--out", str(tmp_path / "out"), "--reps", "100"]) == 0
    md = (tmp_path / "out" / "table1.md").read_text()
    assert "Runs from 6 environments:" in md and "mujoco 2.3.8, cpu cpu 3 (1 runs)" in md


def test_a_cell_of_two_entropy_coefficients_is_refused(tmp_path, capsys):
    """A hand-made GEntmax at ent_coef 0.02 is a GEntmax, but not a seed of the 0.01 cell."""
    for seed in (1, 2):
        write_spec(tmp_path, _spec(method="gentmax", seed=seed))
        write_run(tmp_path / f"HalfCheetah-v4__gentmax002__s{seed}", "HalfCheetah-v4", "gaussian", seed,
                  ent_coef=0.02, total_timesteps=300_000)  # fmt: skip
    assert (
        table1.main([str(tmp_path), "--out", str(tmp_path / "out"), "--methods", "GEntmax", "--reps", "100"])
        == 2
    )
    err = capsys.readouterr().err
    assert "HalfCheetah / GEntmax (sigma_init 0.5) mixes runs of ent_coef 0.01 (2 runs), 0.02 (2 runs)" in err


def test_plots_do_not_import_the_sweep_runner():
    import subprocess
    import sys
    from pathlib import Path

    code = "import sys, plots.table1, plots.make_figures; print('tgppo.sweep' in sys.modules)"
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_table1_seeds_take_ranges_and_refuse_an_empty_one(capsys):
    assert data.parse_list("1-3,7", int) == [1, 2, 3, 7]
    with pytest.raises(SystemExit):
        table1.main(["runs", "--seeds", "5-1"])
    assert "--seeds 5-1: range 5-1 is empty" in capsys.readouterr().err

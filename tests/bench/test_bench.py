"""femgran bench: a two-point campaign on a tiny scene, the charts, and failure detection.

The campaign's scene is the frictionless dry dam break (a = 1, x0 = h0 = 0.1 m, 0.4 m channel,
to t = 0.15 s): its front converges under refinement (DESIGN.md §3.1: "the frictionless front
did"), so the front-curve and deposit errors against the finest FV run must shrink from h = 2 cm
to 1 cm for every method included, the FV reference and the FEM thesis form.
"""

import csv
import json
import math
import os
from pathlib import Path

import pytest

from femgran import bench, scenes
from femgran.run import run

TINY = ("physics.fluid=none", "physics.collisions=false", "physics.friction=false",
        "initial.aspect_ratio=1", "geometry.length=0.4", "time.t_end=0.15",
        "time.output_interval=0.01")
METHODS = ("fv projection", "fem rt0-dg0 thesis projection")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def tiny_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    specs = [bench.make_spec(m, h, 2.5e-3) for m in METHODS for h in (0.02, 0.01)]
    specs.append(bench.make_spec("fv projection", 0.005, 1.25e-3))  # the reference
    specs.append(bench.make_spec("fem taylor-hood", 0.02, 2.5e-3))  # refused by the backend
    return bench.campaign("accuracy", "set1", specs, out, TINY, timeout=600)


def _read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_csv_has_one_row_per_run_with_the_columns(tiny_campaign):
    out = tiny_campaign["out"]
    with open(out / "runs.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert tuple(header) == bench.CSV_COLUMNS
    rows = _read_csv(out / "runs.csv")
    assert len(rows) == 6
    for r in rows:
        if r["status"] != "completed":
            continue
        assert int(r["steps"]) > 0 and int(r["dofs"]) > 0
        assert float(r["wall_time_s"]) > 0 and float(r["peak_rss_mb"]) > 10
        assert float(r["ms_per_step"]) >= sum(float(r[f"ms_{p}"]) for p in bench.PHASES)
        assert float(r["iterations_mean"]) >= 1
        assert r["outcome"] == "stable"
    env = (out / "environment.json").read_text()
    assert '"cores"' in env and '"dolfinx"' in env


def test_refused_option_is_a_row_not_a_crash(tiny_campaign):
    row = next(r for r in tiny_campaign["rows"] if r["method"] == "fem taylor-hood")
    assert row["status"] == "unsupported" and row["outcome"] == "unsupported"
    assert "numerics.fem.element" in row["message"] and "rt0-dg0" in row["message"]


@pytest.mark.parametrize("method", METHODS)
def test_errors_shrink_with_refinement(tiny_campaign, method):
    rows = {float(r["h"]): r for r in tiny_campaign["rows"]
            if r["method"] == method and float(r["dt"]) == 2.5e-3}
    coarse, fine = rows[0.02], rows[0.01]
    for key in ("err_front_fv", "err_deposit_fv", "err_uf_thesis"):
        assert math.isfinite(coarse[key]) and math.isfinite(fine[key])
        assert fine[key] < 0.8 * coarse[key], (key, coarse[key], fine[key])
    # the finest FV run is the reference of every run: its own error is zero
    ref = next(r for r in tiny_campaign["rows"] if float(r["h"]) == 0.005)
    assert ref["err_front_fv"] == 0.0 and ref["ref_fv"] == ref["run"]


def test_fem_thesis_form_matches_fv_at_equal_resolution(tiny_campaign):
    # the two backends are the same scheme (tests/fem/test_crosscheck_fv.py): their errors
    # against the same reference agree, a check that the campaign pairs runs correctly
    by = {(r["method"], float(r["h"])): r for r in tiny_campaign["rows"]}
    for h in (0.02, 0.01):
        assert by[(METHODS[1], h)]["err_front_fv"] == pytest.approx(
            by[(METHODS[0], h)]["err_front_fv"], abs=1e-9)


def test_charts_are_pngs_with_one_series_per_method(tiny_campaign):
    charts = tiny_campaign["charts"]
    for name in ("pareto_fv", "pareto_self", "fronts"):
        path = charts[name]["path"]
        data = path.read_bytes()
        assert data[:8] == PNG_SIGNATURE and len(data) > 10_000, name
    assert charts["pareto_fv"]["labels"] == list(METHODS)
    assert charts["fronts"]["labels"] == list(METHODS)
    # the Pareto front holds only runs of the campaign, the cheapest one first
    names = {r["run"] for r in tiny_campaign["rows"]}
    assert charts["pareto_fv"]["front"] and set(charts["pareto_fv"]["front"]) <= names


def test_pareto_front_and_fastest_within():
    pts = [(1.0, 0.5), (2.0, 0.6), (3.0, 0.1), (4.0, 0.1), (5.0, 0.01)]
    assert bench.pareto_front(pts) == [0, 2, 4]
    rows = [
        {"backend": "fv", "status": "completed", "wall_time_s": 3.0, "e": 0.01},
        {"backend": "fv", "status": "completed", "wall_time_s": 1.0, "e": 0.05},
        {"backend": "fv", "status": "completed", "wall_time_s": 0.5, "e": 0.0},  # reference
        {"backend": "fem", "status": "diverged", "wall_time_s": 0.1, "e": 0.001},
    ]
    best = bench.fastest_within(rows, 0.02, "e")
    assert best["fv"]["wall_time_s"] == 3.0 and best["fem"] is None
    # the reference's own discretisation on 2 ranks (round-off from it) is no approximation
    fem = [
        {"backend": "fem", "method": "m", "h": 0.005, "dt": 0.0025, "status": "completed",
         "wall_time_s": 100.0, "e": 0.0},
        {"backend": "fem", "method": "m", "h": 0.005, "dt": 0.0025, "status": "completed",
         "wall_time_s": 200.0, "e": 5e-16},
        {"backend": "fem", "method": "m", "h": 0.01, "dt": 0.0025, "status": "completed",
         "wall_time_s": 20.0, "e": 0.5},
    ]
    assert bench.fastest_within(fem, 0.02, "e")["fem"] is None
    fem[2]["e"] = 0.01
    assert bench.fastest_within(fem, 0.02, "e")["fem"]["wall_time_s"] == 20.0


@pytest.mark.parametrize(
    "record, outcome",
    [
        ({"status": "completed", "summary": {"steps_not_converged": 0}}, "stable"),
        ({"status": "completed", "summary": {"steps_not_converged": 3}}, "unconverged"),
        ({"status": "diverged", "message": "c: negative volume fraction -0.02"}, "oscillating"),
        ({"status": "diverged", "message": "u: energy growth: kinetic energy"}, "oscillating"),
        ({"status": "diverged", "message": "c: outflow Courant number 1.5 > 1"}, "diverged"),
        ({"status": "diverged", "message": "u: 3 non-finite values"}, "diverged"),
        ({"status": "diverged", "message": "p: packing complementarity not reached"},
         "diverged"),
        ({"status": "unsupported", "message": "numerics.fem.element"}, "unsupported"),
    ],
)
def test_classify(record, outcome):
    assert bench.classify(record) == outcome


# -- failure detection is the solvers' (issue 5, stability map) --------------------------------
STAB = ("physics.fluid=none", "physics.collisions=false", "initial.aspect_ratio=1",
        "geometry.length=0.4", "time.t_end=0.3", "time.output_interval=0.05",
        "time.stop_at_rest=false", "output.paraview=false", "output.png=false")


@pytest.mark.parametrize(
    "backend, numerics, words",
    [
        # no stabilisation (no Courant halving) and Δt = 50 ms, 10× the transport limit
        ("fv", ("numerics.fv.dx=0.02", "numerics.fv.dt=0.05", "numerics.fv.max_halvings=0"),
         ("outflow Courant number", "> 1")),
        ("fem", ("numerics.fem.h=0.02", "numerics.fem.dt=0.05", "numerics.fem.max_halvings=0"),
         ("outflow Courant number", "> 1")),
    ],
)
def test_unstable_configuration_is_caught_within_a_few_steps(backend, numerics, words):
    result = run(scenes.resolve("set1", STAB + numerics), backend)
    s = result.summary
    assert s["status"] == "diverged"
    assert s["steps"] <= 3
    for w in words:
        assert w in s["message"]
    assert "step" in s["message"] and "c at cell" in s["message"]
    assert bench.classify({"status": s["status"], "message": s["message"]}) in (
        "diverged", "oscillating")


@pytest.mark.parametrize(
    "backend, numerics",
    [
        ("fv", ("numerics.fv.dx=0.02", "numerics.fv.dt=0.0025", "numerics.fv.max_halvings=0")),
        ("fem", ("numerics.fem.h=0.02", "numerics.fem.dt=0.0025", "numerics.fem.max_halvings=0")),
    ],
)
def test_stable_configuration_is_not_flagged(backend, numerics):
    result = run(scenes.resolve("set1", STAB + numerics), backend)
    s = result.summary
    assert s["status"] == "completed", s["message"]
    assert s["steps"] == 120 and s["steps_not_converged"] == 0
    assert bench.classify({"status": s["status"], "summary": s}) == "stable"


def test_campaign_specs_cover_the_issue_grid():
    specs = bench.accuracy_specs(quick=True)
    for method in ("fv projection", "fem rt0-dg0 thesis projection",
                   "fem rt0-dg0 tensor regularised"):
        mine = [s for s in specs if s.method == method]
        assert len({s.h for s in mine}) >= 3 and len({s.dt for s in mine}) >= 2
    assert {s.ranks for s in specs if s.backend == "fem"} == {1, 2}
    assert any("sign_width" in s.params for s in specs if s.backend == "fv")
    assert any("sign_width" in s.params for s in specs if s.backend == "fem")
    declared = {"fem taylor-hood", "fem p1p1-pspg"}
    assert declared <= {s.method for s in specs}
    assert len({s.name for s in specs}) == len(specs)  # one folder per run
    stab = bench.stability_specs(quick=True)
    for backend in ("fv", "fem"):
        assert {s.params.get("max_halvings") for s in stab if s.backend == backend} >= {0, 6}
    assert any(s.params.get("viscosity_floor") == 0.0 for s in stab)
    # from inside to well beyond the transport limit h/u_F, u_F ~ sqrt(2 g h0), h0 = 0.2 m
    for h in {s.h for s in stab}:
        limit = h / math.sqrt(2 * 9.81 * 0.2)
        dts = [s.dt for s in stab if s.h == h]
        assert min(dts) <= 0.5 * limit and max(dts) >= 4 * limit


def test_cli_lists_the_speed_campaign(capsys):
    from femgran.cli import main

    assert main(["bench", "speed", "--backend", "fem", "--ranks", "1", "2", "--list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2
    assert all("numerics.fem.h=0.00714" in ln and "numerics.fem.dt=0.0025" in ln
               for ln in lines)
    assert lines[1].split()[0].endswith("-n2")


def test_reuse_keeps_a_finished_run(tiny_campaign):
    spec = bench.make_spec("fv projection", 0.02, 2.5e-3)
    first = next(r for r in tiny_campaign["records"] if r["spec"]["h"] == 0.02
                 and r["spec"]["method"] == "fv projection")
    again = bench.execute(spec, "set1", [*bench.CAMPAIGN_DEFAULTS, *TINY],
                          tiny_campaign["out"], reuse=True)
    assert again["process_wall_s"] == first["process_wall_s"]
    assert again["summary"]["wall_time_s"] == first["summary"]["wall_time_s"]


def test_stability_chart_has_one_map_per_variant(tmp_path):
    rows = []
    for halvings in (6, 0):
        for dt in (2.5e-3, 5e-2):
            bad = halvings == 0 and dt > 1e-2
            rows.append({"method": "fv projection", "max_halvings": halvings, "sign_width": "",
                         "viscosity_floor": "", "dt": dt, "h": 0.02,
                         "outcome": "diverged" if bad else "stable",
                         "fail_step": 1 if bad else ""})
    chart = bench.chart_stability(rows, tmp_path)
    assert chart["labels"] == ["fv projection halvings=6", "fv projection halvings=0"]
    assert chart["outcomes"] == ["stable", "diverged"]
    assert chart["path"].read_bytes()[:8] == PNG_SIGNATURE


def test_timeout_ends_the_run_and_its_ranks(tmp_path):
    spec = bench.make_spec("fem rt0-dg0 thesis projection", 0.01, 2.5e-3, ranks=2)
    # 10 s of simulated time: the run cannot complete within the 1 s limit
    rec = bench.execute(spec, "set1", [*bench.CAMPAIGN_DEFAULTS, *TINY, "time.t_end=10",
                                       "time.stop_at_rest=false"], tmp_path, timeout=1.0)
    assert rec["status"] == "timeout" and "1 s" in rec["message"]
    assert bench.classify(rec) == "timeout"
    # ended before it completed: no summary, or (mpiexec passes the signal on as an interrupt)
    # the run's own "interrupted" summary with the output kept so far
    summary = tmp_path / spec.name / "summary.json"
    assert not summary.exists() or json.loads(summary.read_text())["status"] == "interrupted"
    # no process of this run (mpiexec, its proxy or a rank) is left
    run_dir = str(tmp_path / spec.name).encode()
    left = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            if run_dir in Path(f"/proc/{pid}/cmdline").read_bytes():
                left.append(pid)
        except OSError:
            pass
    assert not left

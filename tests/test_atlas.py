"""Atlases: `lsm_ocp.atlas.sweep` on dask.distributed, its file, the CLI `sweep`/`atlas`."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import lsm_ocp
from lsm_ocp import FileError
from lsm_ocp.cli import main
from lsm_ocp.orbit.verify import floquet_multipliers
from lsm_ocp.scale.atlas import grid_axes, journal_path, load_atlas, sample_mode, sweep

xr = pytest.importorskip("xarray")
distributed = pytest.importorskip("distributed")

SYSTEM = "double-pendulum-s1"
GRID = {"stiffness": [-100.0, 8.0, 12.0], "rest_angle": [0.0, 0.1]}  # -100: no minimum
ENERGY_MAX, ENERGIES = 0.5, [0.3, 0.5]  # J; 0.3 J is re-solved, 0.5 J a traced mode
TOL = 1e-10


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster started by the test, reached through its address (a stand-in for a
    remote scheduler)."""
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as running:
        yield running.scheduler_address


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """The module's sweep on lsm_ocp's own local cluster (2 worker processes), in a file."""
    path = tmp_path_factory.mktemp("atlas") / "atlas.nc"
    atlas = sweep(
        SYSTEM,
        GRID,
        modes=[1, 2],
        energy_max=ENERGY_MAX,
        energies=ENERGIES,
        workers=2,
        out=path,
        families=True,
        progress=False,
    )
    return atlas, path


def test_a_sweep_equals_direct_calls_cell_by_cell(swept):
    atlas, _ = swept
    ds = atlas.dataset
    base = lsm_ocp.library.get(SYSTEM)
    for k in GRID["stiffness"][1:]:
        for r in GRID["rest_angle"]:
            system = base.with_params(stiffness=k, rest_angle=r)
            report = lsm_ocp.analyze(system)
            cell = ds.sel(stiffness=k, rest_angle=r)
            assert cell["rosenberg"].item() == float(report.rosenberg_predicted)
            assert np.allclose(cell["equilibrium"], report.equilibrium, rtol=0, atol=TOL)
            for mode in (1, 2):
                at = cell.sel(mode=mode)
                family = lsm_ocp.trace_family(system, mode, ENERGY_MAX, progress=False)
                assert at["status"].item() == "done"
                assert abs(at["omega_squared"] - report.omega_squared[mode - 1]) <= TOL
                assert abs(at["resonance_margin"] - report.resonance_margins[mode - 1]) <= TOL
                assert abs(at["reach"] - family.energies.max()) <= TOL
                assert at["stop_kind"].item() == family.stop.kind.name
                assert at["modes_traced"].item() == len(family)
                points = [p.energy for p in family.special_points]
                assert np.allclose(at["special_energy"][: len(points)], points, atol=TOL)
                for E in ENERGIES:
                    # the traced mode where one lies at E, else re-solved there
                    mode_E = next((m for m in family.modes if abs(m.energy - E) <= 1e-9), None)
                    mode_E = mode_E or family.mode_at(E)
                    sampled = at.sel(energy=E)
                    assert abs(sampled["period"] - mode_E.period) <= TOL
                    assert np.allclose(sampled["q0"], mode_E.q0, rtol=0, atol=TOL)
                    assert np.allclose(sampled["q1"], mode_E.q1, rtol=0, atol=TOL)
                    gap = mode_E.verification.potential_gap
                    assert abs(sampled["potential_gap"] - gap) <= TOL
                    mu = floquet_multipliers(system, mode_E.q0, mode_E.period, mode_E.params)
                    mu = np.delete(mu, np.argsort(np.abs(mu - 1))[:2])  # the trivial pair
                    assert sampled["stable"].item() == float(np.all(np.abs(mu) <= 1 + 1e-6))
                kept = atlas.family(mode, stiffness=k, rest_angle=r)
                assert np.allclose(kept.energies, family.energies, rtol=0, atol=TOL)
                assert np.allclose(kept.brake_points, family.brake_points, rtol=0, atol=TOL)


def test_a_failing_cell_is_recorded_and_the_sweep_goes_on(swept):
    atlas, _ = swept
    status = atlas.dataset["status"]
    assert (status.sel(stiffness=-100.0) == "failed").all()
    assert (status.sel(stiffness=[8.0, 12.0]) == "done").all()
    assert len(atlas.failures) == 4  # two rest angles x two modes
    for failure in atlas.failures:
        assert failure["params"]["stiffness"] == -100.0
        assert (
            failure["error"].startswith("ModelError")
            and "no strict local minimum" in (failure["error"])
        )
    assert np.isnan(atlas.dataset["period"].sel(stiffness=-100.0)).all()
    assert atlas.complete and not atlas.interrupted


def test_the_file_is_read_back_with_xarray(swept, tmp_path):
    atlas, path = swept
    assert not journal_path(path).exists()  # the file holds everything
    with xr.open_dataset(path, engine="h5netcdf") as opened:
        ds = opened.load()
    sizes = {"stiffness": 3, "rest_angle": 2, "mode": 2, "energy": 2, "coordinate": 2}
    assert {d: ds.sizes[d] for d in sizes} == sizes
    assert ds["period"].dims == ("stiffness", "rest_angle", "mode", "energy")
    assert ds["q0"].dims[-1] == "coordinate" and ds["rosenberg"].dims == ("stiffness", "rest_angle")
    for name in ("period", "q0", "q1", "potential_gap", "stable", "omega_squared", "reach"):
        assert np.array_equal(ds[name].values, atlas.dataset[name].values, equal_nan=True), name
    assert [str(s) for s in ds["stop_kind"].values.ravel()] == [
        str(s) for s in atlas.dataset["stop_kind"].values.ravel()
    ]
    assert json.loads(ds.attrs["grid"]) == [{"label": k, "values": v} for k, v in GRID.items()]
    model = json.loads(str(ds["model"].values.item()))
    assert model["fingerprint"] == lsm_ocp.library.get(SYSTEM).fingerprint
    loaded = load_atlas(path)
    assert not loaded.system.differences(lsm_ocp.library.get(SYSTEM))
    assert not loaded.system_at(stiffness=8.0, rest_angle=0.1).differences(
        lsm_ocp.library.get(SYSTEM).with_params(stiffness=8.0, rest_angle=0.1)
    )
    if pytest.importorskip("zarr"):
        loaded.save(tmp_path / "atlas.zarr")
        again = load_atlas(tmp_path / "atlas.zarr")
        assert np.array_equal(again.dataset["q1"], ds["q1"], equal_nan=True)
        with pytest.raises(FileError, match="refusing to overwrite"):
            loaded.save(tmp_path / "atlas.zarr")


def test_the_atlas_figure_draws_every_cell_it_is_given(swept, tmp_path):
    from matplotlib.patches import Rectangle

    from lsm_ocp.viz.plot import atlas_figure

    atlas, _ = swept
    ds = atlas.dataset
    figure = atlas_figure(atlas, tmp_path / "atlas.png", quantities=["period", "reach"])
    assert (tmp_path / "atlas.png").stat().st_size > 10_000
    panels = figure.axes[:4]  # 2 quantities x 2 modes, row by row; the colour bars follow
    assert [ax.get_title() for ax in panels[:2]] == ["mode 1", "mode 2"]
    assert panels[-1].get_xlabel() == "stiffness" and panels[0].get_ylabel() == "rest_angle"
    rosenberg = int(np.sum(ds["rosenberg"].values == 1))
    hatched = [p for p in panels[0].patches if isinstance(p, Rectangle) and p.get_hatch()]
    assert rosenberg > 0 and len(hatched) == rosenberg  # the Rosenberg cells, each once
    failed = int(np.sum(ds["status"].sel(mode=1).values == "failed"))
    crosses = [line for line in panels[0].lines if line.get_marker() == "x"]
    assert failed == 2 and sum(len(line.get_xdata()) for line in crosses) == failed
    colours = panels[0].collections[0].get_array()  # the heatmap of mode 1's period
    period = ds["period"].sel(mode=1, energy=ENERGIES[-1]).transpose("rest_angle", "stiffness")
    assert np.allclose(np.ma.filled(colours, np.nan).ravel(), period.values.ravel(), equal_nan=True)
    lines = atlas_figure(atlas, select={"rest_angle": 0.1}, quantities=["period"])
    drawn = lines.axes[0].lines[0].get_ydata()
    expected = ds["period"].sel(mode=1, rest_angle=0.1, energy=ENERGIES[-1]).values
    assert np.allclose(drawn, expected, equal_nan=True)
    with pytest.raises(ValueError, match="not a grid value"):
        atlas_figure(atlas, select={"rest_angle": 0.3})


FORMATS = (".nc", ".zarr")


@pytest.fixture(scope="module")
def small_files(tmp_path_factory):
    """The smallest atlas with every kind of text (a failed cell, a done one with its
    family), in memory and saved in each format."""
    pytest.importorskip("zarr")
    atlas = sweep(
        SYSTEM,
        {"stiffness": [-100.0, 10.0]},
        modes=[1],
        energy_max=0.2,
        energies=[0.2],
        workers=1,
        families=True,
        progress=False,
    )
    folder = tmp_path_factory.mktemp("formats")
    for suffix in FORMATS:
        atlas.save(folder / f"small{suffix}")
    return atlas, folder


def test_an_atlas_reads_back_the_same_from_nc_and_from_zarr(small_files):
    from lsm_ocp.scale.atlas import records_of

    atlas, folder = small_files
    nc, zarr = (load_atlas(folder / f"small{suffix}") for suffix in FORMATS)
    xr.testing.assert_identical(nc.dataset, zarr.dataset)
    assert nc.dataset["status"].dtype == zarr.dataset["status"].dtype == np.dtype("<U6")
    computed = json.dumps(records_of(atlas.dataset), sort_keys=True)  # NaN as NaN
    for loaded in (nc, zarr):
        assert json.dumps(records_of(loaded.dataset), sort_keys=True) == computed
        assert loaded.summary() == atlas.summary()
        assert [f["failure"] for f in loaded.failures] == [f["failure"] for f in atlas.failures]
        family = loaded.family(1, stiffness=10.0)
        assert np.array_equal(family.energies, atlas.family(1, stiffness=10.0).energies)


@pytest.mark.parametrize("suffix", FORMATS)
def test_an_atlas_read_back_plots(small_files, tmp_path, capsys, suffix):
    """`atlas_figure(load_atlas(...))` and `lsm-ocp atlas FILE --plot` from either format
    (from .zarr both failed: "cannot cast dtype StringDType() to StrDType")."""
    from lsm_ocp.viz.plot import atlas_figure

    path = small_files[1] / f"small{suffix}"
    figure = atlas_figure(load_atlas(path), tmp_path / "api.png", quantities=["period", "reach"])
    crosses = [line for line in figure.axes[0].lines if line.get_marker() == "x"]
    assert sum(len(line.get_xdata()) for line in crosses) == 1  # the failed cell, read back
    assert main(["atlas", str(path), "--plot", str(tmp_path / "cli.png")]) == 0
    assert "wrote" in capsys.readouterr().out
    assert (tmp_path / "cli.png").stat().st_size > 10_000


def test_grid_keys_name_parameters_and_entries_as_design_does():
    pendulum = lsm_ocp.library.n_link_pendulum(3)
    axes = grid_axes(pendulum, {"stiffness[2]": [10, 20], "rest_angle": [0.0]})
    assert [(a.dim, a.name, a.entry) for a in axes] == [
        ("stiffness_2", "stiffness", 1),
        ("rest_angle", "rest_angle", None),
    ]
    from lsm_ocp.scale.atlas import cell_params

    values = cell_params(pendulum, axes, (1, 0))
    assert values == {"stiffness": [20.0, 20.0, 20.0], "rest_angle": [0.0, 0.0, 0.0]}
    values = cell_params(pendulum, axes, (0, 0))
    assert values["stiffness"] == [20.0, 10.0, 20.0]
    double = lsm_ocp.library.get(SYSTEM)
    for grid, message in (
        ({"stiffness[1]": [1.0]}, "scalar parameter"),
        ({"mass": [1.0]}, "not a parameter"),
        ({"stiffness": []}, "non-empty"),
        ({"stiffness": [1.0, 1.0]}, "repeated"),
    ):
        with pytest.raises(ValueError, match=message):
            grid_axes(double, grid)
    with pytest.raises(ValueError, match=r"stiffness\[4\]"):
        grid_axes(pendulum, {"stiffness[4]": [1.0]})


KILLED = """
import sys
from lsm_ocp.scale.atlas import sweep

if __name__ == "__main__":
    sweep("double-pendulum-s1", {"stiffness": [8.0, 10.0, 12.0]}, modes=[1, 2],
          energy_max=0.5, max_step=0.02, energies=[0.5], workers=1, out=sys.argv[1],
          progress=False)
"""


def _wait_for_records(journal, count, process, timeout=60):
    """Wait until `journal` holds `count` records (or the process ended)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and process.poll() is None:
        if journal.exists() and len(journal.read_text().splitlines()) > count:
            return
        time.sleep(0.02)


def test_a_killed_sweep_resumes_without_recomputing_finished_cells(tmp_path, cluster):
    script, out = tmp_path / "killed.py", tmp_path / "killed.nc"
    script.write_text(KILLED)
    process = subprocess.Popen([sys.executable, str(script), str(out)])
    journal = journal_path(out)
    _wait_for_records(journal, 1, process)
    process.kill()  # SIGKILL: no chance to write the file
    process.wait(timeout=30)
    lines = journal.read_text().splitlines()
    finished = [json.loads(line) for line in lines[1:] if line.endswith("}")]
    assert 1 <= len(finished) < 6, "the sweep ended before it was killed: make it longer"
    options = {"modes": [1, 2], "energy_max": 0.5, "max_step": 0.02, "energies": [0.5]}
    grid = {"stiffness": [8.0, 10.0, 12.0]}
    with pytest.raises(FileError, match="stopped before it finished"):
        sweep(SYSTEM, grid, workers=1, out=out, progress=False, **options)
    atlas = sweep(SYSTEM, grid, client=cluster, out=out, resume=True, progress=False, **options)
    assert atlas.complete and not atlas.failures and not journal.exists()
    for record in finished:  # kept as they were: the wall time of the first run
        cell = atlas.dataset.isel(stiffness=record["cell"][0]).sel(mode=record["mode"])
        assert cell["seconds"].item() == record["seconds"]
    direct = lsm_ocp.trace_family(
        lsm_ocp.library.get(SYSTEM).with_params(stiffness=10.0),
        2,
        0.5,
        max_step=0.02,
        progress=False,
    )
    assert (
        abs(
            atlas.dataset["period"].sel(stiffness=10.0, mode=2, energy=0.5)
            - sample_mode(direct, 0.5).period
        )
        <= TOL
    )


SPEC = """
system = "double-pendulum-s1"
modes = [1, 2]
energy_max = 0.5
max_step = 0.02
energies = [0.25, 0.5]
[grid]
stiffness = {start = 8.0, stop = 12.0, num = 3}
rest_angle = [0.0, 0.1]
[output]
file = "spec.nc"
"""


def test_sigint_stops_the_cli_sweep_keeping_finished_cells_and_resume_completes_it(
    tmp_path, cluster, capsys
):
    """Ctrl-C reaches the whole process group (the local workers too): the sweep stops,
    exits 130 and keeps its finished cells; --resume on a running scheduler completes it."""
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    out = tmp_path / "spec.nc"
    process = subprocess.Popen(
        [sys.executable, "-m", "lsm_ocp", "sweep", str(spec), "--workers", "2"],
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    _wait_for_records(journal_path(out), 1, process)
    os.killpg(process.pid, signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert "interrupted" in stderr and "Traceback" not in stderr
    status = load_atlas(out).dataset["status"].values
    assert 1 <= (status == "done").sum() < status.size
    assert main(["sweep", str(spec)]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert main(["sweep", str(spec), "--resume", "--scheduler", cluster]) == 0
    assert (load_atlas(out).dataset["status"].values == "done").all()
    assert main(["atlas", str(out), "--plot", str(tmp_path / "atlas.png")]) == 0
    assert (tmp_path / "atlas.png").stat().st_size > 0
    other = tmp_path / "other.toml"
    other.write_text(SPEC.replace("num = 3", "num = 2"))
    assert main(["sweep", str(other), "--resume", "--out", str(out)]) == 2
    assert "another sweep" in capsys.readouterr().err


KILLED_CELL = {"stiffness": 9.0, "mode": 1}  # the cell whose first run kills its worker
FRAGILE_GRID = {"stiffness": [8.0, 9.0, 10.0, 11.0]}
FRAGILE_OPTIONS = {"modes": [1, 2], "energy_max": 0.5, "max_step": 0.02, "energies": [0.5]}


@contextlib.contextmanager
def fragile_cluster(deaths_allowed):
    """A LocalCluster of 2 workers whose scheduler runs a task again after its worker
    died `deaths_allowed` times, each worker holding only the task it runs (so that a
    death costs that task alone); yields (address, client)."""
    import dask

    settings = {
        "distributed.scheduler.allowed-failures": deaths_allowed,
        "distributed.scheduler.worker-saturation": 1.0,
    }
    with (
        dask.config.set(settings),
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        yield cluster.scheduler_address, client


def kill_worker_on_first_run(client, marker, stiffness, mode):
    """In every worker of `client`: the task of (stiffness, mode) kills its own worker
    process, inside its trace, the first time it runs (it creates `marker`, holding the
    process id; later runs find it and trace as usual)."""

    def install():
        from lsm_ocp.scale import cell

        traced = getattr(cell.trace_family, "__wrapped__", cell.trace_family)

        def trace_family(system, traced_mode, *args, **kwargs):
            if traced_mode == mode and float(system.params["stiffness"]) == stiffness:
                try:
                    with open(marker, "x") as file:
                        file.write(str(os.getpid()))
                except FileExistsError:
                    pass
                else:
                    os.kill(os.getpid(), signal.SIGKILL)
            return traced(system, traced_mode, *args, **kwargs)

        trace_family.__wrapped__ = traced
        cell.trace_family = trace_family

    client.run(install)


def test_a_cell_whose_worker_dies_is_recorded_as_such_and_resume_computes_it(tmp_path):
    """On a cluster that does not run a task again: the cell is a WORKER_DIED failure
    (one try), the sweep goes on, and a resume computes that cell alone."""
    from lsm_ocp.scale.cell import FailureKind

    out, marker = tmp_path / "died.nc", tmp_path / "killed"
    with fragile_cluster(0) as (address, client):
        kill_worker_on_first_run(client, marker, **KILLED_CELL)
        atlas = sweep(
            SYSTEM, FRAGILE_GRID, client=address, out=out, progress=False, **FRAGILE_OPTIONS
        )
        assert marker.exists() and atlas.complete and atlas.retried == 0
        for failures in (atlas.failures, load_atlas(out).failures):
            assert len(failures) == 1, failures
            [failure] = failures
            assert (failure["params"], failure["mode"]) == ({"stiffness": 9.0}, 1)
            assert failure["failure"].kind is FailureKind.WORKER_DIED
            assert failure["failure"].attempts == 1
            assert failure["error"].startswith("KilledWorker")
        resumed = sweep(
            SYSTEM,
            FRAGILE_GRID,
            client=address,
            out=out,
            resume=True,
            progress=False,
            **FRAGILE_OPTIONS,
        )
    assert resumed.complete and not resumed.failures
    seconds = resumed.dataset["seconds"]
    before = atlas.dataset["seconds"]
    assert np.isfinite(seconds.sel(stiffness=9.0, mode=1)).item()
    kept = (before != seconds).sum().item()  # only the failed cell was computed again
    assert kept == 1


def test_a_worker_that_dies_does_not_stop_the_sweep(tmp_path):
    """A worker killed while it runs a task (its task lost): dask's scheduler runs the
    task again on another worker, and the atlas is complete."""
    out, marker = tmp_path / "killed-worker.nc", tmp_path / "killed"
    with fragile_cluster(1) as (address, client):
        kill_worker_on_first_run(client, marker, **KILLED_CELL)
        atlas = sweep(
            SYSTEM, FRAGILE_GRID, client=address, out=out, progress=False, **FRAGILE_OPTIONS
        )
        assert int(marker.read_text()) not in client.run(os.getpid).values()  # replaced
    assert atlas.retried == 1
    assert atlas.complete and not atlas.failures


def test_trace_families_runs_on_a_running_cluster(cluster):
    system = lsm_ocp.library.double_pendulum("s1", mass=0.5)
    families = lsm_ocp.trace_families(
        system, modes=(2, 1), client=cluster, energy_max=0.3, progress=False
    )
    assert [f.mode for f in families] == [2, 1]
    for family in families:
        direct = lsm_ocp.trace_family(system, family.mode, 0.3, progress=False)
        assert np.allclose(family.brake_points, direct.brake_points, rtol=0, atol=1e-12)
        assert family.system is system


def test_sweep_options_are_checked_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="energies must lie"):
        sweep(SYSTEM, {"stiffness": [10.0]}, energy_max=1.0, energies=[2.0])
    with pytest.raises(ValueError, match=r"not 'a\.csv'"):
        sweep(SYSTEM, {"stiffness": [10.0]}, energy_max=1.0, out=tmp_path / "a.csv")
    with pytest.raises(ValueError, match="exclude each other"):
        sweep(
            SYSTEM,
            {"stiffness": [10.0]},
            energy_max=1.0,
            out=tmp_path / "a.nc",
            resume=True,
            overwrite=True,
        )
    with pytest.raises(ValueError, match="workers must be"):
        sweep(SYSTEM, {"stiffness": [10.0]}, energy_max=1.0, workers=0)


def test_a_cell_that_computed_no_mode_counts_as_failed(tmp_path, capsys):
    """energy_max = 1e300: the family stops START_FAILED with no mode; the cell is a
    failure (status, kind NO_MODE, the stop in its error), and the sweep exits 1."""
    spec = tmp_path / "absurd.toml"
    spec.write_text(
        'system = "double-pendulum-s1"\nmodes = [1]\nenergy_max = 1e300\nenergies = [0.2]\n'
        "[grid]\nstiffness = [10.0]\n"
    )
    out = tmp_path / "absurd.nc"
    assert main(["sweep", str(spec), "--workers", "1", "--out", str(out)]) == 1
    stdout, err = capsys.readouterr()
    assert "0 done, 1 failed" in stdout
    assert "mode 1 failed: no mode computed (START_FAILED" in err
    (failure,) = load_atlas(out).failures
    assert failure["failure"].kind.name == "NO_MODE"

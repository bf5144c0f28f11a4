"""mpi_jobs/costs.py: packing costs against N read from a real job file."""
import importlib.util
import json
import pathlib

import numpy as np

from forcechains.io.store import open_store
from forcechains.io.tasks import record_job, write_task
from forcechains.spec import parse_spec
from forcechains.tasks import expand_tasks, run_task

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _costs():
    spec = importlib.util.spec_from_file_location("costs", ROOT / "mpi_jobs" / "costs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_costs_are_the_medians_of_the_task_records(tmp_path, capsys):
    costs = _costs()
    spec = parse_spec({"seed": 2, "grid": {"n_f": 21}, "packings": [
        {"law": "hertz", "pressure": 1e-2, "n_particles": n, "count": 3, "levels": 1} for n in (64, 128, 256)]})
    job = tmp_path / "job.h5"
    results = [run_task(task) for task in expand_tasks(spec)]
    with open_store(job, "a") as f:
        record_job(f, spec.to_json(), spec.f_grid)
        for r in results:
            write_task(f, r)
    rows = costs.set_costs(str(job))
    assert [r["n"] for r in rows] == [64, 128, 256] and all(r["done"] == 3 for r in rows)
    for row, n in zip(rows, (64, 128, 256)):
        mine = [r for r in results if r.task.params["n_particles"] == n]
        assert row["cpu_s"] == np.median([r.cpu_s for r in mine])
        assert row["fire_iterations"] == np.median([r.summary["info"]["iterations"] for r in mine])
    law, = costs.growth_laws(rows)
    assert law["n_range"] == [64, 256] and np.isfinite(law["fire_iterations"])
    assert costs.main([str(job), "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["sets"]) == 3

"""The benchmark runs end to end on a tiny workload and reports every figure (no timing asserted)."""

from __future__ import annotations

import math

from datafactory.benchmarks.bench import bench_manifest, run_bench
from datafactory.benchmarks.bench_table import print_table


def test_run_bench_reports_every_figure_on_a_tiny_workload(tmp_path):
    man = bench_manifest()
    man = man.model_copy(
        update={
            "run": man.run.model_copy(update={"shards": 2, "samples_per_shard": 2}),
            "camera": man.camera.model_copy(update={"width": 48, "height": 48}),
            "scenes": man.scenes.model_copy(
                update={
                    "count": 1,
                    "procedural": man.scenes.procedural.model_copy(
                        update={"rooms_x": 1, "rooms_y": 2}
                    ),
                }
            ),
        }
    )
    assert man.labels.grid == (3, 3) and man.audit.density_samples == 0
    res = run_bench(
        man,
        repeats=1,
        stage_samples=1,
        workdir=tmp_path,
        adaptive_samples=3,
        backends=("raycast", "raster"),
    )
    assert res["backend"] == "raster" and set(res["backends"]) == {"raycast", "raster"}
    for fig in res["backends"].values():  # both backends measured on the same workload
        assert fig["seconds_per_sample"]["label_paint_fast"] > 0
        assert all(v > 0 for v in fig["samples_per_s"].values())
    agree = res["backend_agreement"]["raster"]
    assert agree["samples"] == 3 and agree["hit_agreement"]["median"] >= 0.99
    assert agree["goto_px"]["max"] >= 0 and agree["non_exposing_flips"] >= 0
    print_table(res)  # every row renders
    per = res["seconds_per_sample"]
    for key in (
        "capture",
        "backproject",
        "paint",
        "label_reference",
        "label_paint_fast",
        "label_geometric",
        "label_geometric_exact",
        "write",
    ):
        assert per[key] is not None and per[key] > 0, key
    sps = res["samples_per_s"]
    assert all(v > 0 for v in (sps["workers_1"], sps["workers_2"], sps["run_dataset_workers_2"]))
    assert math.isfinite(res["scaling_efficiency_1_to_2"])
    frame_s = res["yardstick"]["seconds"]
    assert frame_s > 0 and res["yardstick"]["frames"] == 48  # two rounds
    fps = res["frames_per_sample"]  # worker-seconds a sample, in yardstick frames
    assert fps["workers_2"] == 2 / sps["workers_2"] / frame_s
    assert fps["workers_1"] == 1 / sps["workers_1"] / frame_s
    assert all(set(f["frames_per_sample"]) == set(fps) for f in res["backends"].values())
    for w in (1, 2):  # the frame timed on the workers themselves, before and after
        ys = res["yardstick_on_workers"][f"workers_{w}"]
        assert ys["frames"] == 2 * w * 24 and ys["seconds"] > 0
        assert fps[f"workers_{w}_on_workers"] == w / sps[f"workers_{w}"] / ys["seconds"]
        cpu = res["yardstick_on_workers_cpu"][f"workers_{w}"]["seconds"]
        per_sample = res["worker_cpu_s_per_sample"][f"workers_{w}"]
        assert cpu > 0 and per_sample > 0
        assert fps[f"workers_{w}_cpu"] == per_sample / cpu  # the CPU clock's frames a sample
    assert res["bytes_per_sample"] > 48 * 48 * 3
    assert all(v > 0 for v in res["peak_rss_mib_per_worker"].values())
    ada = res["geometric_adaptive"]
    assert ada["stride"] == 4 and ada["samples"] == 3  # over both shards
    if ada["rays_per_pixel"] is not None:  # None when no candidate was valid
        assert 0 < ada["rays_per_pixel"] <= 1 and ada["goto_px"]["max"] >= 0

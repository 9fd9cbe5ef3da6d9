"""What a training step of each size costs here: ``python -m datafactory.train.bench``.

Runs :func:`datafactory.train.fit.train_step` (both stages, the paper's SGD) on
random batches at a size's input resolution, after warm-up steps, and prints the median
seconds per step, per sample, and per epoch of ``--samples`` samples (4,200: the training
part of ``manifests/train-lite.toml``). Reading the shards is not included (about 5 ms a
sample here, in a worker process beside the step with ``num_workers = 1``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from datafactory.train.build import build_model, pick_device, set_threads
from datafactory.train.config import TrainSection
from datafactory.train.fit import make_optimiser, train_step
from datafactory.train.nets import SIZES, as_input


def bench_size(
    size: str, batch: int, steps: int, warmup: int, threads: int, device: str = "auto"
) -> dict[str, float | str]:
    """Median seconds of one training step of ``size`` at batch ``batch``."""
    cfg = TrainSection(size=size, batch_size=batch, threads=threads, device=device)  # type: ignore[arg-type]
    set_threads(cfg)
    dev = pick_device(cfg)
    model = build_model(cfg).to(dev).channels_last().train()
    opts = {
        "depth": make_optimiser(model.depth_net.parameters(), cfg),
        "pixel": make_optimiser(model.pixel_net.parameters(), cfg),
    }
    w, h = SIZES[size].input_wh
    g = torch.Generator().manual_seed(0)
    rgb = as_input(torch.rand(batch, 3, h, w, generator=g), dev)
    depth = as_input(torch.rand(batch, 1, h, w, generator=g) * 8 + 0.5, dev)
    target = (torch.rand(batch, 4, generator=g) * 2 - 1).to(dev)
    blocked = (torch.rand(batch, generator=g) < 0.1).float().to(dev)
    times = []
    for i in range(warmup + steps):
        if dev.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        train_step(model, rgb, depth, target, blocked, cfg, opts)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        if i >= warmup:
            times.append(time.perf_counter() - t)
    step_s = statistics.median(times)
    return {"size": size, "device": str(dev), "step_s": step_s, "sample_s": step_s / batch}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=sorted(SIZES), action="append")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--samples", type=int, default=4200)
    ap.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    a = ap.parse_args(argv)
    for size in a.size or ["lite", "paper"]:
        r = bench_size(size, a.batch, a.steps, a.warmup, a.threads, a.device)
        epoch = float(r["sample_s"]) * a.samples
        print(  # noqa: T201 - a benchmark's report
            f"{size} on {r['device']} ({torch.get_num_threads()} threads), batch {a.batch}: "
            f"{float(r['step_s']):.3f} s/step, {1000 * float(r['sample_s']):.1f} ms/sample, "
            f"{epoch / 60:.1f} min per epoch of {a.samples} samples"
        )


if __name__ == "__main__":  # pragma: no cover
    main()

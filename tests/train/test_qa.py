"""The training QA page's charts, from metrics histories written by hand."""

from __future__ import annotations

import pytest

pytest.importorskip("torch")

from datafactory.train.qa import loss_panels  # noqa: E402


def history(**cols: list[float | None]) -> dict:
    n = len(next(iter(cols.values())))
    return {"history": [{k: v[i] for k, v in cols.items()} for i in range(n)], "baselines": {}}


def test_a_run_that_trains_the_depth_net_charts_its_losses():
    m = history(train_depth_loss=[0.5, 0.4], val_depth_loss=[0.6, 0.5])
    series, title, _, _ = loss_panels(m)[0]
    assert title.startswith("depth net")
    assert series == {"train depth loss": [0.5, 0.4], "val depth loss": [0.6, 0.5]}


def test_a_pixel_stage_on_a_frozen_depth_net_charts_the_blocked_head_instead():
    m = history(
        train_depth_loss=[None, None],
        val_depth_loss=[0.3, 0.3],  # frozen: one flat line
        val_blocked_precision_pred_depth=[0.2, 0.4],
        val_blocked_recall_pred_depth=[0.9, 0.8],
        val_blocked_precision_gt_depth=[0.5, 0.6],
        val_blocked_recall_gt_depth=[0.7, 0.7],
    )
    series, title, _, _ = loss_panels(m)[0]
    assert title.startswith("blocked head") and "predicted depth" in title
    assert series == {"precision": [0.2, 0.4], "recall": [0.9, 0.8]}


def test_a_pixel_stage_on_true_depth_charts_that_heads_scores():
    m = history(
        train_pixel_loss=[0.1, 0.05],
        val_blocked_precision_gt_depth=[0.5, 0.6],
        val_blocked_recall_gt_depth=[0.7, 0.75],
    )
    series, title, _, _ = loss_panels(m)[0]
    assert "true depth" in title and series["recall"] == [0.7, 0.75]

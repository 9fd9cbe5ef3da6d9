"""The typed figures write ``metrics.json``'s keys as they always were (readers of older
files, the QA page and the size curve go by them)."""

from __future__ import annotations

from datafactory.train.metrics import (
    Baselines,
    BlindScores,
    BlockedScores,
    CandidateScores,
    DepthScores,
    EpochLosses,
    EpochRecord,
    EvalResult,
    PixelScores,
    metrics_record,
)


def full_result() -> EvalResult:
    pixels = PixelScores(
        1.0, 2.0, 1.5, 5.0, BlockedScores(0.5, None, 0.25), 1.6, 5.5, CandidateScores(0.4, 3.0)
    )
    return EvalResult(pixels, pixels, 0.25, DepthScores(0.9, 0.2, 0.5, 0.7))


def test_a_validation_pass_with_every_part_writes_every_key_in_order():
    per_source = [
        "goto_rmse_px_{}_depth",
        "lookat_rmse_px_{}_depth",
        "rmse_px_{}_depth",
        "rmse_224px_{}_depth",
        "rmse_px_{}_depth_single",
        "rmse_224px_{}_depth_single",
        "candidate_top1_{}_depth",
        "candidate_goto_rmse_px_{}_depth",
        "blocked_precision_{}_depth",
        "blocked_recall_{}_depth",
        "blocked_called_{}_depth",
    ]
    want = [k.format(s) for s in ("gt", "pred") for k in per_source]
    want += ["blocked_rate", "depth_loss", "depth_abs_rel", "depth_rmse_m", "depth_delta1"]
    rec = full_result().record()
    assert list(rec) == want
    assert rec["rmse_224px_pred_depth_single"] == 5.5 and rec["blocked_recall_gt_depth"] is None


def test_parts_a_run_lacks_leave_their_keys_out():
    depth_only = EvalResult(None, None, None, DepthScores(0.9, 0.2, 0.5, 0.7))
    assert list(depth_only.record()) == [
        "depth_loss",
        "depth_abs_rel",
        "depth_rmse_m",
        "depth_delta1",
    ]
    plain = PixelScores(1.0, 2.0, 1.5, 5.0, BlockedScores(None, None, 0.0))
    rec = EvalResult(plain, None, 0.0, None).record()
    assert "rmse_px_gt_depth_single" not in rec and "candidate_top1_gt_depth" not in rec
    assert "rmse_px_pred_depth" not in rec and rec["blocked_rate"] == 0.0


def test_an_epochs_row_and_the_final_figures():
    base = Baselines(BlindScores(1.0, 2.0, 3.0, 4.0), BlindScores(5.0, 6.0, 2.5, 8.0))
    row = EpochRecord(2, EpochLosses(0.5, None, 0.1), 12, 3.0, 1.0, full_result()).record()
    assert list(row)[:7] == [
        "epoch",
        "train_depth_loss",
        "train_pixel_loss",
        "train_blocked_loss",
        "train_samples",
        "train_s",
        "val_s",
    ]
    m = metrics_record({"train_samples": 24}, [row], base)
    assert m["final"] == full_result().record() and m["best_blind_rmse_px"] == 2.5
    assert m["baselines"]["mean_label_rmse_224px"] == 8.0 and m["paper_rmse_px"] == 29.23
    assert m["full_epoch_train_s_estimate"] == 3.0 / 12 * 24

"""The op-time profiler: op classification from HLO text, and a real traced eval call."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import profile_ops
from experiments.benchmark import Case, eval_call
from jaxshift import nn, shift, steps

HLO = """HloModule jit_example, entry_computation_layout={(f32[4,8]{1,0})->f32[4]{0}}

%fused_dot (param_0: f32[4,8], param_1: f32[8,6]) -> f32[4,6] {
  %param_0 = f32[4,8]{1,0} parameter(0)
  %param_1 = f32[8,6]{1,0} parameter(1)
  ROOT %dot.1 = f32[4,6]{1,0} dot(%param_0, %param_1), lhs_contracting_dims={1}, rhs_contracting_dims={0}
}

%fused_batched (param_0: f32[2,3,4], param_1: f32[2,4,4]) -> f32[2,3,4] {
  %param_0 = f32[2,3,4]{2,1,0} parameter(0)
  %param_1 = f32[2,4,4]{2,1,0} parameter(1)
  ROOT %dot.2 = f32[2,3,4]{2,1,0} dot(%param_0, %param_1), lhs_batch_dims={0}, lhs_contracting_dims={2}, rhs_batch_dims={0}, rhs_contracting_dims={1}
}

%region_add (a: f32[], b: f32[]) -> f32[] {
  %a = f32[] parameter(0)
  %b = f32[] parameter(1)
  ROOT %add.3 = f32[] add(%a, %b)
}

%fused_reduce (param_0: f32[4,6]) -> f32[4] {
  %param_0 = f32[4,6]{1,0} parameter(0)
  %multiply.4 = f32[4,6]{1,0} multiply(%param_0, %param_0)
  %constant.5 = f32[] constant(0)
  ROOT %reduce.6 = f32[4]{0} reduce(%multiply.4, %constant.5), dimensions={1}, to_apply=%region_add
}

%fused_gather (param_0: f32[4,6], param_1: s32[4,1]) -> f32[4,6] {
  %param_0 = f32[4,6]{1,0} parameter(0)
  %param_1 = s32[4,1]{1,0} parameter(1)
  %gather.7 = f32[4,6]{1,0} gather(%param_0, %param_1), offset_dims={1}, collapsed_slice_dims={0}, start_index_map={0}, index_vector_dim=1, slice_sizes={1,6}
  ROOT %negate.8 = f32[4,6]{1,0} negate(%gather.7)
}

ENTRY %main.9 (x: f32[4,8]) -> f32[4] {
  %x = f32[4,8]{1,0} parameter(0)
  %w = f32[8,6]{1,0} constant({...})
  %mm = f32[4,6]{1,0} fusion(%x, %w), kind=kCustom, calls=%fused_dot
  %idx = s32[4,1]{1,0} constant({...})
  %g = f32[4,6]{1,0} fusion(%mm, %idx), kind=kLoop, calls=%fused_gather
  %p = f32[4,8]{1,0} pad(%x, %w), padding=0_0x0_0
  %relu = f32[4,6]{1,0} maximum(%g, %g)
  ROOT %r = f32[4]{0} fusion(%relu), kind=kInput, calls=%fused_reduce
}
"""


def test_classify_sorts_entry_ops_by_what_they_compute() -> None:
    ops = profile_ops.classify(HLO)
    assert {name: op.kind for name, op in ops.items()} == {
        "x": "other", "w": "other", "mm": "matmul", "idx": "other", "g": "gather", "p": "pad",
        "relu": "elementwise", "r": "reduction",
    }
    batched = HLO.replace("calls=%fused_dot", "calls=%fused_batched")
    assert profile_ops.classify(batched)["mm"].kind == "matmul (batched)"
    with pytest.raises(ValueError, match="no ENTRY"):
        profile_ops.classify(HLO[: HLO.index("ENTRY")])


def test_profile_of_a_real_eval_call_finds_every_matmul(tmp_path) -> None:
    # V=12, T=8, batch 2: small enough to compile in a second or two.
    report = profile_ops.run(Case("hand", 12, 1, 8, 18), "eval", batch_size=2, calls=2, top=5)
    kinds = report["kinds"]
    # 10 gcn linear maps, 3 gcn down convs, 10 temporal linears, 2 residual convs, the frame mean
    # and the classifier; one interpolation matmul per temporal shift (2 per block).
    assert kinds["matmul"]["ops"] == 27
    assert kinds["matmul (batched)"]["ops"] == 20
    assert all(entry["ms_per_call"] >= 0 for entry in kinds.values())
    assert len(report["top_ops"]) == 5
    assert report["top_ops"][0]["ms_per_call"] >= report["top_ops"][-1]["ms_per_call"]
    json_path, md_path = profile_ops.write_report(report, tmp_path)
    assert json.loads(json_path.read_text())["kinds"]["matmul"]["ops"] == 27
    assert "| matmul | 27 |" in md_path.read_text()


def test_cli_rejects_unknown_cases_and_frames(capsys) -> None:
    with pytest.raises(SystemExit):
        profile_ops.main(["--case", "tail"])
    assert "unknown case 'tail'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        profile_ops.main(["--case", "hand", "--frames", "10"])
    assert "multiple of 4" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        profile_ops.main(["--case", "hand", "--ablate", "--rounds", "0"])
    assert "--rounds must be >= 1" in capsys.readouterr().err


def test_replaced_parts_take_effect_and_are_restored() -> None:
    case = Case("hand", 12, 1, 8, 18)
    full, _ = eval_call(case, 2)
    logits = np.asarray(full())
    originals = (nn.batch_norm, shift.temporal_shift, shift.spatial_shift)
    planned = shift.apply_temporal_plan
    # The joint pass's stand-in differs only where xpos is not ~0 (its own test below).
    for part in [part for part in profile_ops.ABLATED_PARTS if part != "joint pass"]:
        with profile_ops.replaced([part]):
            ablated, _ = eval_call(case, 2)
            assert not np.allclose(np.asarray(ablated()), logits), part
            assert steps.make_train_step.cache_info().currsize == 0
    assert (nn.batch_norm, shift.temporal_shift, shift.spatial_shift) == originals
    assert shift.apply_temporal_plan is planned
    restored, _ = eval_call(case, 2)
    np.testing.assert_array_equal(np.asarray(restored()), logits)
    with pytest.raises(RuntimeError, match="inside"):
        with profile_ops.replaced(["batch norm", "spatial shift"]):
            raise RuntimeError("raised inside the block")
    assert (nn.batch_norm, shift.temporal_shift, shift.spatial_shift) == originals
    with pytest.raises(ValueError, match="unknown parts \\['dropout'\\]"):
        with profile_ops.replaced(["dropout"]):
            pass


@pytest.mark.parametrize("gradient", ["reference", "autodiff"])
def test_frames_only_stand_in_is_the_shift_at_xpos_zero_and_ignores_xpos(gradient) -> None:
    key_x, key_y, key_g = jax.random.split(jax.random.key(3), 3)
    x = jax.random.normal(key_x, (4, 5, 2, 8))
    ypos = jax.random.uniform(key_y, (4,), minval=-3, maxval=3)
    cotangent = jax.random.normal(key_g, (4, 5, 2, 4))

    def value_and_grads(xpos):
        def loss(x, xpos, ypos):
            return jnp.sum(shift.temporal_shift(x, xpos, ypos, stride=2, gradient=gradient) * cotangent)
        return jax.value_and_grad(loss, argnums=(0, 1, 2))(x, xpos, ypos)

    zero, moved = jnp.zeros(4), jnp.full((4,), 0.5)
    exact_at_zero, exact_moved = value_and_grads(zero), value_and_grads(moved)
    with profile_ops.replaced(["joint pass"]):
        frames_only = value_and_grads(moved)
    (value, (grad_x, grad_xpos, grad_ypos)) = frames_only
    (want_value, (want_x, _, want_ypos)) = exact_at_zero
    for got, want in ((value, want_value), (grad_x, want_x), (grad_ypos, want_ypos)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(grad_xpos), 0.0)  # xpos does not reach its output
    assert not np.allclose(float(frames_only[0]), float(exact_moved[0]))
    assert shift.temporal_shift.__name__ == "temporal_shift"  # restored

    plan_at_zero = shift.temporal_plan(zero, ypos, num_joints=5, frames=8, stride=2)
    plan_moved = shift.temporal_plan(moved, ypos, num_joints=5, frames=8, stride=2)
    with profile_ops.replaced(["joint pass"]):
        planned = shift.apply_temporal_plan(x, plan_moved)
    np.testing.assert_allclose(np.asarray(planned), np.asarray(shift.apply_temporal_plan(x, plan_at_zero)),
                               rtol=1e-6, atol=1e-6)


def test_ablation_report_has_every_variant(tmp_path) -> None:
    case = Case("hand", 12, 1, 8, 18)
    report = profile_ops.run(case, "eval", batch_size=2, calls=1, top=3)
    rows = profile_ops.ablate(case, "eval", batch_size=2, rounds=2)
    profile_ops.add_ablation(report, rows, rounds=2)
    assert [row["variant"] for row in report["ablation"]] == [name for name, _ in profile_ops.ABLATION_VARIANTS]
    assert report["ablation"][-1]["removed"] == ["batch norm", "temporal shift", "spatial shift"]
    # A variant that failed to run would leave a zero or missing time.
    assert all(row["best_ms"] > 0 and 0 < row["fraction_of_peak"] for row in report["ablation"])
    _, md_path = profile_ops.write_report(report, tmp_path)
    text = md_path.read_text()
    assert "Ablation (2 interleaved rounds)" in text
    assert "| 1x1 convolutions only |" in text and "-0.0 ms" not in text

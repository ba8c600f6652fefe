"""benchmarks/profile_trace.py's HLO attribution: a kernel name maps back to its opcode, shape,
jax op_name and the source line of this repository that traced it."""

import os
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.profile_trace import hlo_index, kernel_key, summarise  # noqa: E402


def _scan_matmul(w, x):
    def body(c, _):
        return jnp.tanh(c @ w).sum(0, keepdims=True) + c, None  # the line the dot comes from
    return jax.lax.scan(body, x, None, length=3)[0]


def test_hlo_index_attributes_fusions_to_source_lines():
    compiled = jax.jit(_scan_matmul).lower(jnp.ones((8, 8)), jnp.ones((4, 8))).compile()
    index = hlo_index(compiled.as_text(), prefer="test_profile_trace")
    dots = [v for v in index.values() if v["opcode"] in ("dot", "fusion", "custom-call")
            and any("dot_general" in o for o in [v["op_name"], *v["inner_ops"]])]
    assert dots, sorted(index)
    line = _scan_matmul.__code__.co_firstlineno + 2
    assert any(f"test_profile_trace.py:{line} (" in d["source"] for d in dots), dots
    assert all(d["shape"].startswith("f32[4,8]") for d in dots if d["opcode"] == "dot")
    # the path is cut to start at the preferred component
    assert all(d["source"].startswith("test_profile_trace.py") for d in dots)


def _h(x):
    return jnp.sin(x) * 3.0  # the innermost frame


def _g(x):
    return _h(x) + 1.0  # its caller


def test_hlo_index_walks_stack_frames_innermost_first():
    """XLA prints a frame's parent as id + 1; the source chain must read h <- g, not stop at h
    or jump elsewhere."""
    compiled = jax.jit(lambda x: jnp.cos(_g(x))).lower(jnp.ones(4)).compile()
    index = hlo_index(compiled.as_text(), prefer="test_profile_trace")
    sources = [v["source"] for v in index.values() if "jit(<lambda>)/sin" in v["op_name"]
               or any("/sin" in o for o in v["inner_ops"])]
    h_line = _h.__code__.co_firstlineno + 1
    g_line = _g.__code__.co_firstlineno + 1
    want = (f"test_profile_trace.py:{h_line} (_h) <- test_profile_trace.py:{g_line} (_g)")
    assert any(src.startswith(want) for src in sources), (want, sources)


def test_summarise_groups_device_time_by_source():
    index = {"fusion_3": dict(opcode="fusion", shape="f32[2]", op_name="jit(f)/add",
                              source="cqm_jax/agents.py:10 (update)", inner_ops=[]),
             "custom_call_7": dict(opcode="custom-call", shape="f32[4,4]", op_name="jit(f)/dot",
                                   source="cqm_jax/networks.py:5 (MLP)", inner_ops=[]),
             "custom_call_9": dict(opcode="custom-call", shape="f32[4,4]", op_name="jit(f)/dot",
                                   source="cqm_jax/agents.py:20 (actor)", inner_ops=[])}
    events = [dict(name="fusion_3", dur=30.0), dict(name="fusion_3", dur=10.0),
              # one cuBLAS kernel name, two gemm instructions: each event by its own hlo_op
              dict(name="sm90_xmma_gemm", dur=50.0, args=dict(hlo_op="custom-call.7")),
              dict(name="sm90_xmma_gemm", dur=70.0, args=dict(hlo_op="custom-call.9")),
              dict(name="memcpy32_post", dur=20.0)]
    s = summarise(events, top=10, index=index)
    by = {r["source"]: r["total_ms"] for r in s["by_source"]}
    assert by["cqm_jax/networks.py:5 (MLP)"] == 0.05
    assert by["cqm_jax/agents.py:20 (actor)"] == 0.07
    assert by["cqm_jax/agents.py:10 (update)"] == 0.04
    assert by["(not in the HLO: library kernel or runtime)"] == 0.02
    top = {r["name"]: r for r in s["top"]}
    assert top["fusion_3"]["count"] == 2 and top["fusion_3"]["hlo"]["opcode"] == "fusion"
    gemm = top["sm90_xmma_gemm"]["hlo"]  # the instruction with most of the row's time
    assert gemm["instruction"] == "custom_call_9" and gemm["instructions"] == 2
    assert abs(gemm["share_of_row"] - 70 / 120) < 1e-9
    assert "hlo" not in top["memcpy32_post"]
    assert kernel_key("gemm_fusion_dot.261") == "gemm_fusion_dot_261"

#!/usr/bin/env python3
"""Export the DoggyBot-interface policy backbones to ONNX, with their doggy-rt specs.

Builds three networks with the Playful DoggyBot deploy observation (56 values, see
`doggybot_*.toml`) and 12 joint actions, with seeded random weights:

- ``doggybot_mlp``: MLP 56-512-256-128-12 (ELU).
- ``doggybot_gru``: one-layer GRU (hidden 256) + 3-layer MLP head 256-512-256-12 (ELU); the hidden
  state is a model input ``h_in`` [1, 1, 256] and output ``h_out``, carried by the runtime.
- ``doggybot_transformer``: a pre-norm Transformer encoder (d 64, 4 heads, 2 layers) over the
  last 8 observations; the past 7 observations are a state tensor ``ctx_in`` [1, 7, 56] that the
  graph itself shifts (``ctx_out``), so the runtime only carries it.

It also writes the small test fixtures of services/policy/tests/fixtures.

The graphs are written with the ``onnx`` package's helper API (no torch needed:
``pip install onnx numpy``; add ``onnxruntime`` to cross-check). To export YOUR trained network:
replace ``rng``-drawn weights by your checkpoint's tensors (same layouts: Gemm weights are
[out, in] with transB=1, GRU W/R/B follow the ONNX GRU operator, gates z, r, h), or export it
with ``torch.onnx.export`` using the same input/output names and shapes, then copy and edit the
matching ``.toml``. The runtime binds inputs and outputs by name and checks their shapes against
the spec before anything runs (``doggy-rt check --policy SPEC``).

Usage: python3 policies/export_policies.py [--out policies] [--fixtures services/policy/tests/fixtures]
"""

import argparse
import os

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OBS = 56
ACT = 12
OPSET = 17


class Builder:
    """Accumulates nodes and initializers of one graph."""

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)
        self.nodes = []
        self.inits = []
        self.n = 0

    def name(self, stem):
        self.n += 1
        return f"{stem}_{self.n}"

    def const(self, stem, array):
        name = self.name(stem)
        array = np.asarray(array)
        assert array.dtype in (np.float32, np.int64), f"{stem}: {array.dtype}"
        self.inits.append(numpy_helper.from_array(array, name))
        return name

    def weight(self, stem, shape, fan_in):
        # Scaled so activations stay O(1) through the stack (like an orthogonal/Xavier init).
        w = (self.rng.standard_normal(shape) / np.sqrt(fan_in)).astype(np.float32)
        return self.const(stem, w)

    def op(self, op_type, inputs, stem=None, outputs=None, **attrs):
        outs = outputs or [self.name(stem or op_type.lower())]
        self.nodes.append(helper.make_node(op_type, inputs, outs, **attrs))
        return outs[0] if len(outs) == 1 else outs

    def gemm(self, x, n_in, n_out):
        w = self.weight("w", (n_out, n_in), n_in)
        b = self.const("b", (0.01 * self.rng.standard_normal(n_out)).astype(np.float32))
        return self.op("Gemm", [x, w, b], transB=1)

    def mlp(self, x, sizes, out_name=None):
        """ELU between layers, none after the last."""
        for i in range(len(sizes) - 1):
            x = self.gemm(x, sizes[i], sizes[i + 1])
            if i < len(sizes) - 2:
                x = self.op("Elu", [x], alpha=1.0)
        if out_name:
            self.op("Identity", [x], outputs=[out_name])
        return x

    def matmul(self, x, n_in, n_out):
        w = self.weight("w", (n_in, n_out), n_in)
        b = self.const("b", np.zeros(n_out, np.float32))
        return self.op("Add", [self.op("MatMul", [x, w]), b])

    def layer_norm(self, x, d):
        scale = self.const("ln_g", np.ones(d, np.float32))
        bias = self.const("ln_b", np.zeros(d, np.float32))
        return self.op("LayerNormalization", [x, scale, bias], axis=-1, epsilon=1e-5)

    def model(self, inputs, outputs, name):
        graph = helper.make_graph(self.nodes, name, inputs, outputs, self.inits)
        model = helper.make_model(
            graph,
            opset_imports=[helper.make_opsetid("", OPSET)],
            producer_name="doggy-rt export_policies.py",
        )
        model.ir_version = 8
        onnx.checker.check_model(model)
        return model


def f32(name, shape):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, shape)


def mlp_policy(seed=1):
    b = Builder(seed)
    b.mlp("obs", [OBS, 512, 256, 128, ACT], out_name="actions")
    return b.model([f32("obs", [1, OBS])], [f32("actions", [1, ACT])], "doggybot_mlp")


def gru_policy(seed=2, hidden=256):
    b = Builder(seed)
    x = b.op("Unsqueeze", ["obs", b.const("axes", np.array([0], np.int64))])  # [seq 1, batch 1, obs]
    w = b.weight("gru_w", (1, 3 * hidden, OBS), OBS)
    r = b.weight("gru_r", (1, 3 * hidden, hidden), hidden)
    bias = b.const("gru_b", np.zeros((1, 6 * hidden), np.float32))
    _, h_out = b.op(
        "GRU",
        [x, w, r, bias, "", "h_in"],
        outputs=["gru_y", "h_out"],
        hidden_size=hidden,
        linear_before_reset=1,  # what torch.nn.GRU exports
    )
    feat = b.op("Reshape", [h_out, b.const("shape", np.array([1, hidden], np.int64))])
    b.mlp(feat, [hidden, 512, 256, ACT], out_name="actions")
    return b.model(
        [f32("obs", [1, OBS]), f32("h_in", [1, 1, hidden])],
        [f32("actions", [1, ACT]), f32("h_out", [1, 1, hidden])],
        "doggybot_gru",
    )


def transformer_policy(seed=3, history=8, d=64, heads=4, layers=2, ffn=128):
    b = Builder(seed)
    k = history
    obs3 = b.op("Unsqueeze", ["obs", b.const("axes", np.array([1], np.int64))])  # [1, 1, OBS]
    ctx = b.op("Concat", ["ctx_in", obs3], axis=1)  # [1, K, OBS], oldest first
    b.op(
        "Slice",
        [
            ctx,
            b.const("st", np.array([1], np.int64)),
            b.const("en", np.array([k], np.int64)),
            b.const("ax", np.array([1], np.int64)),
        ],
        outputs=["ctx_out"],
    )
    pos = b.const("pos", (0.02 * b.rng.standard_normal((k, d))).astype(np.float32))
    x = b.op("Add", [b.matmul(ctx, OBS, d), pos])  # [1, K, d]
    dh = d // heads
    split = b.const("split_shape", np.array([1, k, heads, dh], np.int64))
    merge = b.const("merge_shape", np.array([1, k, d], np.int64))
    inv_sqrt = b.const("inv_sqrt", np.array(1.0 / np.sqrt(dh), np.float32))
    for _ in range(layers):
        h = b.layer_norm(x, d)

        def heads_of(t):
            return b.op("Transpose", [b.op("Reshape", [t, split])], perm=[0, 2, 1, 3])

        q = heads_of(b.matmul(h, d, d))
        kk = heads_of(b.matmul(h, d, d))
        v = heads_of(b.matmul(h, d, d))
        scores = b.op("Mul", [b.op("MatMul", [q, b.op("Transpose", [kk], perm=[0, 1, 3, 2])]), inv_sqrt])
        att = b.op("MatMul", [b.op("Softmax", [scores], axis=-1), v])  # [1, H, K, dh]
        att = b.op("Reshape", [b.op("Transpose", [att], perm=[0, 2, 1, 3]), merge])
        x = b.op("Add", [x, b.matmul(att, d, d)])
        h = b.layer_norm(x, d)
        f = b.matmul(b.op("Elu", [b.matmul(h, d, ffn)], alpha=1.0), ffn, d)
        x = b.op("Add", [x, f])
    x = b.layer_norm(x, d)
    last = b.op(
        "Reshape",
        [
            b.op(
                "Slice",
                [
                    x,
                    b.const("st", np.array([k - 1], np.int64)),
                    b.const("en", np.array([k], np.int64)),
                    b.const("ax", np.array([1], np.int64)),
                ],
            ),
            b.const("flat", np.array([1, d], np.int64)),
        ],
    )
    b.mlp(last, [d, 128, ACT], out_name="actions")
    return b.model(
        [f32("obs", [1, OBS]), f32("ctx_in", [1, k - 1, OBS])],
        [f32("actions", [1, ACT]), f32("ctx_out", [1, k - 1, OBS])],
        "doggybot_transformer",
    )


def elementwise_fixture(op, name, n=ACT):
    """actions = op(obs) over 12 values: lets tests see exactly how the runtime maps joints."""
    b = Builder(0)
    b.op(op, ["obs"], outputs=["actions"])
    return b.model([f32("obs", [1, n])], [f32("actions", [1, n])], name)


def counter_fixture():
    """actions = obs + s, s_out = s + 1 (a 1x1 state): shows state carry and reset exactly."""
    b = Builder(0)
    b.op("Add", ["obs", "s_in"], outputs=["actions"])
    b.op("Add", ["s_in", b.const("one", np.ones((1, 1), np.float32))], outputs=["s_out"])
    return b.model(
        [f32("obs", [1, ACT]), f32("s_in", [1, 1])],
        [f32("actions", [1, ACT]), f32("s_out", [1, 1])],
        "counter",
    )


def write_reference(model, path, steps=3):
    """onnxruntime's outputs for seeded observations, state carried: tract must agree."""
    try:
        import onnxruntime as ort
    except ImportError:
        print("onnxruntime not installed: no reference outputs written")
        return
    import json

    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(42)
    ins = {i.name: [d if isinstance(d, int) else 1 for d in i.shape] for i in sess.get_inputs()}
    outs = [o.name for o in sess.get_outputs()]
    state = {n: np.zeros(s, np.float32) for n, s in ins.items() if n != "obs"}
    record = []
    for _ in range(steps):
        obs = (0.5 * rng.standard_normal(ins["obs"])).astype(np.float32)
        res = dict(zip(outs, sess.run(outs, {"obs": obs, **state})))
        for n in state:
            state[n] = res[n.replace("_in", "_out")]
        record.append({"obs": obs.ravel().tolist(), "actions": res["actions"].ravel().tolist()})
    with open(path, "w") as f:
        json.dump({"model": model.graph.name, "steps": record}, f)
    print(f"{path}: onnxruntime reference, {steps} steps")


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=here)
    ap.add_argument(
        "--fixtures",
        default=os.path.join(here, "..", "services", "policy", "tests", "fixtures"),
    )
    args = ap.parse_args()
    os.makedirs(args.fixtures, exist_ok=True)
    for model in (mlp_policy(), gru_policy(), transformer_policy()):
        path = os.path.join(args.out, model.graph.name + ".onnx")
        onnx.save(model, path)
        print(f"{path}: {os.path.getsize(path)} bytes")
        write_reference(model, os.path.join(args.fixtures, model.graph.name + "_reference.json"))
    for model in (
        elementwise_fixture("Identity", "identity12"),
        elementwise_fixture("Sqrt", "sqrt12"),
        counter_fixture(),
    ):
        path = os.path.join(args.fixtures, model.graph.name + ".onnx")
        onnx.save(model, path)
        print(f"{path}: {os.path.getsize(path)} bytes")


if __name__ == "__main__":
    main()

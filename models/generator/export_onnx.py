#!/usr/bin/env python3
"""Exports a wbumi generator checkpoint (model.safetensors + config.json) to an ONNX file of
the WB-UMI velocity field, the interface `wbumi-velocity-field/1` that wbumi runs through its
own sampler (`variant = "onnx:PATH"` in a suite).

The interface (batch 1, float32, all inputs standardized with the statistics in the file's
metadata):

  inputs   z        [1, 40, 73]  the window: 8 history frames, then 32 noisy future frames
           cond     [1, 40, C]   the time-aligned condition features of those frames
           mask     [1, 40, 1]   1 on the history frames, 0 after
           context  [1, 48, C]   the condition context (the 40 frames and the 8 look-ahead
                                 samples)
           tau      [1]          the flow time in [0, 1)
  output   velocity [1, 40, 73]  dz/dtau (rows of the history are ignored)

  C = 50 (EE condition) or 63 (EE, the 11 oracle root and feet features, their 2 flags).

  metadata_props: wbumi.interface = "wbumi-velocity-field/1"; wbumi.body_dim, wbumi.cond_dim,
  wbumi.history, wbumi.future, wbumi.context_tokens, wbumi.fps (integers as text);
  wbumi.oracle ("true"/"false"); wbumi.standardizer (JSON: body_mean, body_std, ee_mean,
  ee_std, oracle_mean, oracle_std); wbumi.sampling (JSON: the checkpoint's `sampling` block);
  wbumi.source (where the weights came from).

A PyTorch model exports the same interface with torch.onnx.export and these names, shapes and
metadata. Needs: python3 with numpy and onnx (`pip install onnx`).

    python3 models/generator/export_onnx.py models/generator/small out.onnx
"""

import argparse
import hashlib
import json
import os
import struct
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

INTERFACE = "wbumi-velocity-field/1"
BODY_DIM, HISTORY, FUTURE, CONTEXT, FPS = 73, 8, 32, 48, 30


def read_safetensors(path):
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    out = {}
    for name, spec in header.items():
        if name == "__metadata__":
            continue
        if spec["dtype"] != "F32":
            sys.exit(f"{path}: tensor {name} is {spec['dtype']}, not F32")
        a, b = spec["data_offsets"]
        out[name] = np.frombuffer(data[8 + n + a : 8 + n + b], dtype="<f4").reshape(spec["shape"])
    return out


class Graph:
    """A small builder of ONNX nodes with fresh names."""

    def __init__(self, weights):
        self.w = weights
        self.nodes, self.inits, self.count = [], [], 0

    def fresh(self, hint):
        self.count += 1
        return f"{hint}_{self.count}"

    def const(self, value, hint="c"):
        name = self.fresh(hint)
        self.inits.append(numpy_helper.from_array(np.asarray(value), name))
        return name

    def op(self, kind, inputs, hint=None, **attrs):
        out = self.fresh(hint or kind.lower())
        self.nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    def linear(self, x, prefix):
        """candle's Linear: x W^T + b, W (out, in)."""
        wt = self.const(np.ascontiguousarray(self.w[prefix + ".weight"].T), prefix + ".wT")
        y = self.op("MatMul", [x, wt])
        if prefix + ".bias" in self.w:
            y = self.op("Add", [y, self.const(self.w[prefix + ".bias"], prefix + ".b")])
        return y

    def silu(self, x):
        return self.op("Mul", [x, self.op("Sigmoid", [x])])

    def gelu_erf(self, x):
        e = self.op("Erf", [self.op("Mul", [x, self.const(np.float32(1 / np.sqrt(2)))])])
        one_plus = self.op("Add", [e, self.const(np.float32(1.0))])
        return self.op("Mul", [self.op("Mul", [x, one_plus]), self.const(np.float32(0.5))])

    def norm(self, x):
        """Layer norm over the last axis without affine parameters, eps 1e-6."""
        mean = self.op("ReduceMean", [x], axes=[-1], keepdims=1)
        c = self.op("Sub", [x, mean])
        var = self.op("ReduceMean", [self.op("Mul", [c, c])], axes=[-1], keepdims=1)
        return self.op("Div", [c, self.op("Sqrt", [self.op("Add", [var, self.const(np.float32(1e-6))])])])

    def chunk(self, x, k, width):
        """The k-th of the chunks of `width` along the last axis of (1, n*width)."""
        return self.op(
            "Slice",
            [x, self.const(np.array([k * width], np.int64)), self.const(np.array([(k + 1) * width], np.int64)),
             self.const(np.array([-1], np.int64))],
        )

    def modulate(self, x, shift, scale):
        """x (1 + scale) + shift, shift and scale (1, W) broadcast over the tokens."""
        s = self.op("Add", [scale, self.const(np.float32(1.0))])
        return self.op("Add", [self.op("Mul", [x, self.op("Unsqueeze", [s, self.const(np.array([1], np.int64))])]),
                               self.op("Unsqueeze", [shift, self.const(np.array([1], np.int64))])])

    def attention(self, x, kv, prefix, n, m, width, heads):
        hd = width // heads
        def split(t, length):
            r = self.op("Reshape", [t, self.const(np.array([1, length, heads, hd], np.int64))])
            return self.op("Transpose", [r], perm=[0, 2, 1, 3])
        q = split(self.linear(x, prefix + ".q"), n)
        k = split(self.linear(kv, prefix + ".k"), m)
        v = split(self.linear(kv, prefix + ".v"), m)
        kt = self.op("Transpose", [k], perm=[0, 1, 3, 2])
        att = self.op("Div", [self.op("MatMul", [q, kt]), self.const(np.float32(np.sqrt(hd)))])
        att = self.op("Softmax", [att], axis=-1)
        y = self.op("Transpose", [self.op("MatMul", [att, v])], perm=[0, 2, 1, 3])
        y = self.op("Reshape", [y, self.const(np.array([1, n, width], np.int64))])
        return self.linear(y, prefix + ".o")


def build(weights, cfg):
    width, heads, depth = cfg["width"], cfg["heads"], cfg["depth"]
    n, m = cfg["body_tokens"], cfg["context_tokens"]
    g = Graph(weights)
    x = g.linear(g.op("Concat", ["z", "cond", "mask"], axis=-1), "body_in")
    x = g.op("Add", [x, g.const(weights["body_pos"], "body_pos")])
    c = g.op("Add", [g.linear("context", "ctx_in"), g.const(weights["ctx_pos"], "ctx_pos")])
    # sinusoidal flow-time embedding, as wbumi's time_embedding
    half = width // 2
    freqs = np.array([np.exp(-np.log(10000.0) * i / half) * 1000.0 for i in range(half)], np.float32)
    args = g.op("Mul", [g.op("Unsqueeze", ["tau", g.const(np.array([1], np.int64))]), g.const(freqs[None, :], "freqs")])
    temb = g.op("Concat", [g.op("Sin", [args]), g.op("Cos", [args])], axis=-1)
    temb = g.linear(g.silu(g.linear(temb, "t1")), "t2")
    st = g.silu(temb)
    for i in range(depth):
        p = f"blocks.{i}"
        mod = g.linear(st, p + ".ada")
        ch = [g.chunk(mod, k, width) for k in range(9)]
        def gate(k, y):
            return g.op("Mul", [y, g.op("Unsqueeze", [ch[k], g.const(np.array([1], np.int64))])])
        h = g.modulate(g.norm(x), ch[0], ch[1])
        x = g.op("Add", [x, gate(2, g.attention(h, h, p + ".attn", n, n, width, heads))])
        h = g.modulate(g.norm(x), ch[3], ch[4])
        x = g.op("Add", [x, gate(5, g.attention(h, c, p + ".cross", n, m, width, heads))])
        h = g.modulate(g.norm(x), ch[6], ch[7])
        y = g.linear(g.gelu_erf(g.linear(h, p + ".fc1")), p + ".fc2")
        x = g.op("Add", [x, gate(8, y)])
    om = g.linear(st, "out_ada")
    y = g.linear(g.modulate(g.norm(x), g.chunk(om, 0, width), g.chunk(om, 1, width)), "out")
    g.nodes.append(helper.make_node("Identity", [y], ["velocity"]))
    return g


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", help="folder with model.safetensors and config.json")
    ap.add_argument("out", help="the ONNX file to write")
    a = ap.parse_args()
    weights_path = os.path.join(a.checkpoint, "model.safetensors")
    with open(os.path.join(a.checkpoint, "config.json")) as f:
        ckpt = json.load(f)
    cfg = ckpt["options"]["config"]
    weights = read_safetensors(weights_path)
    cond_dim = 63 if cfg.get("oracle") else 50
    if weights["ctx_in.weight"].shape[1] != cond_dim:
        sys.exit(f"{weights_path}: ctx_in.weight takes {weights['ctx_in.weight'].shape[1]} features, config says {cond_dim}")
    g = build(weights, cfg)
    f32 = TensorProto.FLOAT
    inputs = [
        helper.make_tensor_value_info("z", f32, [1, HISTORY + FUTURE, BODY_DIM]),
        helper.make_tensor_value_info("cond", f32, [1, HISTORY + FUTURE, cond_dim]),
        helper.make_tensor_value_info("mask", f32, [1, HISTORY + FUTURE, 1]),
        helper.make_tensor_value_info("context", f32, [1, CONTEXT, cond_dim]),
        helper.make_tensor_value_info("tau", f32, [1]),
    ]
    outputs = [helper.make_tensor_value_info("velocity", f32, [1, HISTORY + FUTURE, BODY_DIM])]
    graph = helper.make_graph(g.nodes, "wbumi_velocity_field", inputs, outputs, g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="wbumi export_onnx.py")
    model.ir_version = 8
    with open(weights_path, "rb") as f:
        sha = hashlib.sha256(f.read()).hexdigest()
    meta = {
        "wbumi.interface": INTERFACE,
        "wbumi.body_dim": str(BODY_DIM),
        "wbumi.cond_dim": str(cond_dim),
        "wbumi.history": str(HISTORY),
        "wbumi.future": str(FUTURE),
        "wbumi.context_tokens": str(CONTEXT),
        "wbumi.fps": str(FPS),
        "wbumi.oracle": "true" if cfg.get("oracle") else "false",
        "wbumi.standardizer": json.dumps(ckpt["standardizer"]),
        "wbumi.sampling": json.dumps(ckpt.get("sampling", {"euler_steps": 8, "smoothing_frames": 0.0})),
        "wbumi.source": f"{a.checkpoint} (model.safetensors sha256 {sha}, {ckpt.get('steps_done', '?')} steps)",
    }
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    tmp = a.out + ".tmp"
    onnx.save(model, tmp)
    os.replace(tmp, a.out)
    print(f"wrote {a.out}: {len(g.nodes)} nodes, {sum(int(np.prod(t.dims)) for t in g.inits)} constants, interface {INTERFACE}, cond_dim {cond_dim}")


if __name__ == "__main__":
    main()

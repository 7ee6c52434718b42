"""Reads a learned model's weights the way a researcher would, with Hugging Face's `safetensors`
and numpy only, and runs the network in numpy.

    python check_safetensors_model.py MODEL_DIR [PROBE.f32 OURS.f32 N [C W]]

Prints one JSON object: the file's metadata and every tensor's name, shape and dtype. With a
probe (raw little-endian f32, as is OURS, the rig's output for it) it also runs the network in
numpy (float64) from the file and `card.json` alone and reports the largest absolute difference
from the rig's output:
- a manifold (ψ/Ψ): N windows of C channels × W frames, already normalised; the first encoder
  level (Conv1d → ReLU → BatchNorm → MaxPool) and the whole autoencoder;
- the regressor (Ω): N robot hands of 21 features, in metres; normalised with the card's input
  normalisation, the transformer, and denormalised to the 72 finger channels.
Exits 1 when a tensor is not f32, or the difference is over 1e-4.
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file

BATCH_NORM_EPS = 1e-5  # burn's BatchNormConfig default, as PyTorch's


def conv1d(x, w, b, pad):
    """PyTorch's conv1d: x [n, c, t], w [out, c, k], stride 1, zero padding `pad` each side."""
    k = w.shape[2]
    xp = np.pad(x, ((0, 0), (0, 0), (pad, pad)))
    windows = np.lib.stride_tricks.sliding_window_view(xp, k, axis=2)  # [n, c, t, k]
    return np.einsum("nctk,ock->not", windows, w) + b[None, :, None]


def conv_transpose1d(x, w, b, stride, pad, out_pad):
    """PyTorch's conv_transpose1d: x [n, in, t], w [in, out, k]."""
    n, _, t = x.shape
    k = w.shape[2]
    full = np.zeros((n, w.shape[1], (t - 1) * stride + k + out_pad))
    contrib = np.einsum("nit,iok->notk", x, w)
    for j in range(k):
        full[:, :, j : j + (t - 1) * stride + 1 : stride] += contrib[:, :, :, j]
    length = (t - 1) * stride - 2 * pad + k + out_pad
    return full[:, :, pad : pad + length] + b[None, :, None]


def batch_norm(x, t, prefix):
    mean, var = t[prefix + ".running_mean"], t[prefix + ".running_var"]
    scale = t[prefix + ".weight"] / np.sqrt(var + BATCH_NORM_EPS)
    return (x - mean[None, :, None]) * scale[None, :, None] + t[prefix + ".bias"][None, :, None]


def relu(x):
    return np.maximum(x, 0.0)


def encoder_level(x, t, level, pad):
    p = f"encoder.{level}"
    x = relu(conv1d(x, t[p + ".conv.weight"], t[p + ".conv.bias"], pad))
    x = batch_norm(x, t, p + ".norm")
    n, c, frames = x.shape
    return x.reshape(n, c, frames // 2, 2).max(axis=3)


def manifold_forward(x, t, config):
    pad = config["kernel"] // 2
    for level in range(config["levels"]):
        x = encoder_level(x, t, level, pad)
    for level in range(config["levels"] - 1):
        p = f"decoder.{level}"
        x = conv_transpose1d(x, t[p + ".conv.weight"], t[p + ".conv.bias"], 2, pad, 1)
        x = batch_norm(relu(x), t, p + ".norm")
    return conv_transpose1d(x, t["output.weight"], t["output.bias"], 2, pad, 1)


def linear(x, t, prefix):
    """PyTorch's linear: weight [out, in]."""
    return x @ t[prefix + ".weight"].T + t[prefix + ".bias"]


def layer_norm(x, t, prefix, eps=1e-5):
    mean = x.mean(axis=-1, keepdims=True)
    var = x.var(axis=-1, keepdims=True)
    return (x - mean) / np.sqrt(var + eps) * t[prefix + ".weight"] + t[prefix + ".bias"]


def gelu(x):
    erf = np.vectorize(math.erf)
    return 0.5 * x * (1.0 + erf(x / math.sqrt(2.0)))


def attention(x, t, prefix, heads):
    n, tokens, width = x.shape
    d_k = width // heads

    def split(name):
        y = linear(x, t, f"{prefix}.{name}")
        return y.reshape(n, tokens, heads, d_k).transpose(0, 2, 1, 3)

    q, k, v = split("query"), split("key"), split("value")
    scores = q @ k.transpose(0, 1, 3, 2) / math.sqrt(d_k)
    scores = np.exp(scores - scores.max(axis=-1, keepdims=True))
    weights = scores / scores.sum(axis=-1, keepdims=True)
    context = (weights @ v).transpose(0, 2, 1, 3).reshape(n, tokens, width)
    return linear(context, t, f"{prefix}.output")


def regressor_forward(robot, t, card):
    """Ω on robot hands [n, 21] (metres) to finger channels [n, 72] (metres)."""
    config = card["config"]
    inp, out = card["normalisers"]
    x = (robot - np.array(inp["mean"])) / np.array(inp["std"])
    n = x.shape[0]
    wrist = linear(x[:, :9], t, "wrist")[:, None, :]
    tips = linear(x[:, 9:21].reshape(n, 4, 3), t, "tip")
    h = np.concatenate([wrist, tips], axis=1) + t["token.weight"][None]
    for layer in range(config["layers"]):
        p = f"encoder.layers.{layer}"
        # burn's pre-norm layer: norm_2 before the attention, norm_1 before the feed-forward.
        h = h + attention(layer_norm(h, t, p + ".norm_2"), t, p + ".mha", config["heads"])
        inner = gelu(linear(layer_norm(h, t, p + ".norm_1"), t, p + ".pwff.linear_inner"))
        h = h + linear(inner, t, p + ".pwff.linear_outer")
    y = linear(h.reshape(n, -1), t, "head")
    return y * np.array(out["std"]) + np.array(out["mean"])


def compare(report, numpy_out, ours):
    diff = float(np.max(np.abs(numpy_out - ours)))
    report["output_shape"] = list(numpy_out.shape)
    report["output_max_abs"] = float(np.max(np.abs(numpy_out)))
    report["max_abs_difference"] = diff
    return diff <= 1e-4


def main():
    model = Path(sys.argv[1])
    path = model / "model.safetensors"
    tensors = load_file(str(path))
    with safe_open(str(path), framework="np") as f:
        metadata = f.metadata()
    card = json.loads((model / "card.json").read_text())
    report = {
        "metadata": metadata,
        "tensors": {k: f"{v.dtype}{list(v.shape)}" for k, v in sorted(tensors.items())},
    }
    ok = all(v.dtype == np.float32 for v in tensors.values())
    t = {k: v.astype(np.float64) for k, v in tensors.items()}
    if len(sys.argv) == 7 and card["kind"] == "manifold":
        shape = [int(a) for a in sys.argv[4:7]]
        probe = np.fromfile(sys.argv[2], dtype="<f4").reshape(shape).astype(np.float64)
        ours = np.fromfile(sys.argv[3], dtype="<f4").reshape(shape)
        config = card["config"]
        level0 = encoder_level(probe, t, 0, config["kernel"] // 2)
        report["encoder_level_0_shape"] = list(level0.shape)
        ok = compare(report, manifold_forward(probe, t, config), ours) and ok
    elif len(sys.argv) == 5 and card["kind"] == "regressor":
        n = int(sys.argv[4])
        probe = np.fromfile(sys.argv[2], dtype="<f4").reshape(n, 21).astype(np.float64)
        ours = np.fromfile(sys.argv[3], dtype="<f4").reshape(n, 72)
        ok = compare(report, regressor_forward(probe, t, card), ours) and ok
    elif len(sys.argv) > 2:
        sys.exit(f"{card['kind']}: the probe's shape is N C W for a manifold, N for the regressor")
    print(json.dumps(report, indent=0))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()

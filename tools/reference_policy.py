#!/usr/bin/env python3
"""PyTorch reference of the CAP policy (VQ-BeT conditioned on the contact anchor), for capstan's tests.

This is an independent PyTorch implementation of the model as the paper and its public code define it
(docs/learned_policies.md lists the facts); its modules carry the released checkpoint's names, so
`torch.save` of its state dicts gives the released layout: top-level `cfg`, `epoch`, `demos`,
`model` (the timm encoder under `model.`), `optimizer`, `scheduler` and `loss_fn` (the head, 169 keys
at the released sizes). The encoder is timm's own ResNet (`timm.create_model("resnet50")`, or timm's
`ResNet` class at small widths for the fixtures).

Inference is argmax: the released configs sample at temperature 1e-6, which is argmax unless two
logits tie within ~1e-5; `fixtures` checks every fixture's margin so that the codes are well defined.

Commands:
  fixtures OUT_DIR     small random checkpoints in the released layout, inputs and expected outputs
                       (committed under learned/tests/fixtures; CI needs no PyTorch)
  full OUT_DIR         a full-size (ResNet-50, width 512) random checkpoint, a window and its expected
                       outputs, for tools/full_parity.sh
  bench                time the authors' shapes on this machine's threads, print JSON
  predict WEIGHTS WINDOW [--json OUT]
                       a checkpoint capstan wrote (`capstan train`, `policy convert`: safetensors with
                       the released names, sizes read from the shapes and the metadata) on a window
                       file of `capstan policy predict`; prints the codes and the action
"""

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from PIL import Image

import timm
from timm.models.resnet import BasicBlock, Bottleneck, ResNet

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


# ----------------------------------------------------------------------------- encoder


class Encoder(nn.Module):
    """The `model` state dict: timm's ResNet under `model.` (the authors' TimmSSL wrapper)."""

    def __init__(self, spec):
        super().__init__()
        if spec["name"] == "resnet50":
            self.model = timm.create_model("resnet50", pretrained=False, num_classes=0)
        else:
            block = {"basic": BasicBlock, "bottleneck": Bottleneck}[spec["block"]]
            self.model = ResNet(
                block=block,
                layers=tuple(spec["layers"]),
                channels=tuple(spec["channels"]),
                stem_width=spec["stem_width"],
                num_classes=0,
            )
            if self.model.conv1.out_channels != spec["stem_width"]:
                self._narrow_plain_stem(spec["stem_width"])
        self.image_size = spec["image_size"]

    def _narrow_plain_stem(self, width):
        """timm 1.0's plain 7x7 stem is always 64 wide (`stem_width` sizes only the deep stems); a
        narrower one is put in here, with the first block's input convolution and shortcut to match."""
        m = self.model
        m.conv1 = nn.Conv2d(3, width, 7, stride=2, padding=3, bias=False)
        m.bn1 = nn.BatchNorm2d(width)
        first = m.layer1[0]
        out = first.conv3.out_channels if hasattr(first, "conv3") else first.conv2.out_channels
        c = first.conv1
        first.conv1 = nn.Conv2d(width, c.out_channels, c.kernel_size, stride=c.stride, padding=c.padding, bias=False)
        if width != out:
            first.downsample = nn.Sequential(nn.Conv2d(width, out, 1, stride=1, bias=False), nn.BatchNorm2d(out))
        else:
            first.downsample = None

    def preprocess(self, images):
        """uint8 HxWx3 arrays -> normalised NCHW at image_size (squashed, bilinear, no antialias)."""
        batch = []
        for img in images:
            x = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float() / 255.0
            x = F.interpolate(
                x[None], size=(self.image_size, self.image_size), mode="bilinear", align_corners=False, antialias=False
            )[0]
            mean = torch.tensor(IMAGENET_MEAN)[:, None, None]
            std = torch.tensor(IMAGENET_STD)[:, None, None]
            batch.append((x - mean) / std)
        return torch.stack(batch)

    def forward(self, images):
        return self.model(self.preprocess(images))


# ----------------------------------------------------------------------------- head


def mlp(in_dim, dims):
    """The authors' MLP (torchvision's layout): Linear, ReLU, Dropout ... Linear, Dropout."""
    layers = []
    for d in dims[:-1]:
        layers += [nn.Linear(in_dim, d), nn.ReLU(), nn.Dropout(0.0)]
        in_dim = d
    layers += [nn.Linear(in_dim, dims[-1]), nn.Dropout(0.0)]
    return nn.Sequential(*layers)


class EncoderMLP(nn.Module):
    def __init__(self, in_dim, out_dim, hidden):
        super().__init__()
        self.encoder = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.fc = nn.Linear(hidden, out_dim)

    def forward(self, x):
        return self.fc(self.encoder(x))


class Codebook(nn.Module):
    def __init__(self, size, dim):
        super().__init__()
        embed = torch.randn(1, size, dim)
        self.register_buffer("initted", torch.tensor([1.0]))
        self.register_buffer("cluster_size", torch.zeros(1, size))
        self.register_buffer("embed_avg", embed.clone())
        self.register_buffer("embed", embed)


class Quantizer(nn.Module):
    def __init__(self, size, dim):
        super().__init__()
        self._codebook = Codebook(size, dim)


class ResidualVQ(nn.Module):
    def __init__(self, groups, size, dim):
        super().__init__()
        self.layers = nn.ModuleList([Quantizer(size, dim) for _ in range(groups)])


class VqVae(nn.Module):
    def __init__(self, groups, size, latent, action_dim, hidden):
        super().__init__()
        self.vq_layer = ResidualVQ(groups, size, latent)
        self.encoder = EncoderMLP(action_dim, latent, hidden)
        self.decoder = EncoderMLP(latent, action_dim, hidden)


class Attention(nn.Module):
    def __init__(self, width, heads, block):
        super().__init__()
        self.c_attn = nn.Linear(width, 3 * width)
        self.c_proj = nn.Linear(width, width)
        self.register_buffer("bias", torch.tril(torch.ones(block, block)).view(1, 1, block, block))
        self.heads = heads

    def forward(self, x):
        b, t, c = x.shape
        q, k, v = self.c_attn(x).split(c, dim=2)
        q, k, v = (z.view(b, t, self.heads, c // self.heads).transpose(1, 2) for z in (q, k, v))
        att = (q @ k.transpose(-2, -1)) / math.sqrt(k.size(-1))
        att = att.masked_fill(self.bias[:, :, :t, :t] == 0, float("-inf")).softmax(-1)
        return self.c_proj((att @ v).transpose(1, 2).contiguous().view(b, t, c))


class GptMlp(nn.Module):
    def __init__(self, width):
        super().__init__()
        self.c_fc = nn.Linear(width, 4 * width)
        self.c_proj = nn.Linear(4 * width, width)

    def forward(self, x):
        return self.c_proj(F.gelu(self.c_fc(x), approximate="tanh"))


class Block(nn.Module):
    def __init__(self, width, heads, block):
        super().__init__()
        self.ln_1 = nn.LayerNorm(width)
        self.attn = Attention(width, heads, block)
        self.ln_2 = nn.LayerNorm(width)
        self.mlp = GptMlp(width)

    def forward(self, x):
        x = x + self.attn(self.ln_1(x))
        return x + self.mlp(self.ln_2(x))


class Gpt(nn.Module):
    def __init__(self, input_dim, width, layers, heads, block, output_dim):
        super().__init__()
        self.transformer = nn.ModuleDict(
            dict(
                wte=nn.Linear(input_dim, width),
                wpe=nn.Embedding(block, width),
                h=nn.ModuleList([Block(width, heads, block) for _ in range(layers)]),
                ln_f=nn.LayerNorm(width),
            )
        )
        self.lm_head = nn.Linear(width, output_dim, bias=False)

    def forward(self, x):
        t = x.shape[1]
        x = self.transformer.wte(x) + self.transformer.wpe(torch.arange(t))[None]
        for block in self.transformer.h:
            x = block(x)
        return self.lm_head(self.transformer.ln_f(x))


class GoalAdapter(nn.Module):
    def __init__(self, goal_dim, out):
        super().__init__()
        self.linear = nn.Linear(goal_dim, out, bias=False)


class VqBet(nn.Module):
    def __init__(self, gpt, vqvae, s):
        super().__init__()
        c, g, a = s["codebook"], s["groups"], s["action_dim"]
        self._gpt_model = gpt
        self._vqvae_model = vqvae
        self._map_to_cbet_preds_bin1 = mlp(s["gpt_output"], s["bin1_hidden"] + [c])
        self._map_to_cbet_preds_bin2 = mlp(s["gpt_output"] + c, s["bin2_hidden"] + [c])
        self._map_to_cbet_preds_offset = mlp(s["gpt_output"], s["offset_hidden"] + [g * c * a])


class Head(nn.Module):
    """The `loss_fn` state dict: the authors' VQBeTLossFn names, the VQ-VAE under both `_rvq` and
    `_vqbet._vqvae_model` (one module registered twice, as in their code)."""

    def __init__(self, feature_dim, s):
        super().__init__()
        half = s["gpt_input"] // 2
        self._obs_mask_token = nn.Parameter(torch.ones(half), requires_grad=False)
        self._obs_adapter = nn.Linear(feature_dim, half, bias=False)
        self._goal_adapter = GoalAdapter(3, half)
        self._rvq = VqVae(s["groups"], s["codebook"], s["latent"], s["action_dim"], s["vqvae_hidden"])
        gpt = Gpt(s["gpt_input"], s["width"], s["layers"], s["heads"], s["block"], s["gpt_output"])
        self._vqbet = VqBet(gpt, self._rvq, s)
        self.codebook = s["codebook"]

    def forward(self, features, anchors):
        """features [T, F] and anchors [T, 3], oldest first, already padded to the window."""
        obs = self._obs_adapter(features)
        goal = self._goal_adapter.linear(anchors)
        gpt_out = self._vqbet._gpt_model(torch.cat([goal, obs], dim=-1)[None])[0]
        last = gpt_out[-1:]
        vb = self._vqbet
        logits1 = vb._map_to_cbet_preds_bin1(last)
        code1 = int(logits1.argmax(-1))
        logits2 = vb._map_to_cbet_preds_bin2(torch.cat([last, F.one_hot(torch.tensor([code1]), self.codebook).float()], 1))
        code2 = int(logits2.argmax(-1))
        offsets = vb._map_to_cbet_preds_offset(last).view(2, self.codebook, -1)
        books = [layer._codebook.embed[0] for layer in vb._vqvae_model.vq_layer.layers]
        latent = books[0][code1] + books[1][code2]
        decoded = vb._vqvae_model.decoder(latent[None])[0]
        action = decoded + offsets[0, code1] + offsets[1, code2]
        margins = [top2_margin(logits1[0]), top2_margin(logits2[0])]
        return dict(gpt_output=gpt_out, codes=[code1, code2], action=action, margins=margins)


def top2_margin(logits):
    top = torch.topk(logits, 2).values
    return float(top[0] - top[1])


# ----------------------------------------------------------------------------- sizes

RELEASED_PICK = dict(
    gpt_input=512, width=512, layers=8, heads=8, block=50, gpt_output=256, codebook=16, groups=2,
    latent=512, action_dim=7, vqvae_hidden=128, bin1_hidden=[512, 512], bin2_hidden=[512],
    offset_hidden=[1024, 1024],
)
FULL_ENCODER = dict(name="resnet50", image_size=224)

SMALL = {
    # Pick-like: bottleneck blocks (resnet50's names), sequential codes, 64 px.
    "small_bottleneck": dict(
        encoder=dict(name="small", block="bottleneck", layers=[1, 1, 1, 1], channels=[8, 16, 32, 64], stem_width=8, image_size=64),
        head=dict(gpt_input=32, width=32, layers=2, heads=2, block=10, gpt_output=32, codebook=4, groups=2, latent=16,
                  action_dim=7, vqvae_hidden=24, bin1_hidden=[32, 32], bin2_hidden=[32], offset_hidden=[48, 48]),
    ),
    # Close-like: basic blocks (resnet18/34's names), three heads, 48 px from non-square frames.
    "small_basic": dict(
        encoder=dict(name="small", block="basic", layers=[2, 1, 1, 1], channels=[8, 16, 16, 32], stem_width=8, image_size=48),
        head=dict(gpt_input=48, width=24, layers=1, heads=3, block=6, gpt_output=24, codebook=6, groups=2, latent=12,
                  action_dim=7, vqvae_hidden=16, bin1_hidden=[24, 24], bin2_hidden=[24], offset_hidden=[32, 32]),
    ),
}


def randomise(module, gen, scale=1.0):
    """Random weights everywhere, batch-norm statistics included (so that folding them is tested)."""
    with torch.no_grad():
        for name, p in module.named_parameters():
            if name.endswith("_obs_mask_token"):
                continue
            fan_in = p.shape[1] if p.ndim >= 2 else 1
            for d in p.shape[2:]:
                fan_in *= d
            if "bn" in name or "downsample.1" in name or "ln_" in name:
                if name.endswith("weight"):
                    p.copy_(0.5 + torch.rand(p.shape, generator=gen))
                else:
                    p.copy_(0.1 * torch.randn(p.shape, generator=gen))
            elif p.ndim == 1:
                p.copy_(0.1 * torch.randn(p.shape, generator=gen))
            else:
                p.copy_(scale * torch.randn(p.shape, generator=gen) / math.sqrt(fan_in))
        for name, b in module.named_buffers():
            if name.endswith("running_mean"):
                b.copy_(0.1 * torch.randn(b.shape, generator=gen))
            elif name.endswith("running_var"):
                b.copy_(0.5 + torch.rand(b.shape, generator=gen))
            elif name.endswith("embed"):
                b.copy_(torch.randn(b.shape, generator=gen))


def checkpoint(encoder, head, spec):
    """The released top-level layout (the optimizer and scheduler as an untrained run saves them)."""
    return dict(
        cfg=dict(spec=spec, note="capstan reference fixture: random weights"),
        epoch=0,
        demos=0,
        model=encoder.state_dict(),
        optimizer=dict(state={}, param_groups=[dict(lr=1e-4, params=[])]),
        scheduler=dict(last_epoch=0),
        loss_fn=head.state_dict(),
    )


def sidecar(spec):
    """What the shapes cannot say: the head count and the encoder's input size."""
    return dict(gpt_heads=spec["head"]["heads"], image_size=spec["encoder"]["image_size"])


def run_window(encoder, head, frames, anchors, window=3):
    """The policy step on a history: pad by repeating the first entry, encode, run the head."""
    frames = list(frames)[-window:]
    anchors = list(anchors)[-window:]
    while len(frames) < window:
        frames.insert(0, frames[0])
        anchors.insert(0, anchors[0])
    with torch.no_grad():
        features = encoder(frames)
        out = head(features, torch.tensor(np.array(anchors), dtype=torch.float32))
    out["features"] = features
    return out


def synthetic_image(rng, h, w):
    """A smooth image with edges: gradients and rectangles, so that resizing matters."""
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([xx * 255 / max(w - 1, 1), yy * 255 / max(h - 1, 1), (xx + yy) * 127 / max(w + h - 2, 1)], -1)
    for _ in range(4):
        y0, x0 = rng.integers(0, h - 2), rng.integers(0, w - 2)
        img[y0 : y0 + rng.integers(2, h // 2 + 2), x0 : x0 + rng.integers(2, w // 2 + 2)] = rng.integers(0, 256, 3)
    img += rng.normal(0, 8, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def tensor_list(t):
    return [float(v) for v in t.reshape(-1)]


def make_case(encoder, head, rng, out_dir, prefix, sizes, history):
    names, frames, anchors = [], [], []
    for i, (h, w) in enumerate(sizes[:history]):
        img = synthetic_image(rng, h, w)
        name = f"{prefix}_frame{i}.png"
        Image.fromarray(img).save(os.path.join(out_dir, name))
        names.append(name)
        frames.append(img)
        anchors.append([float(v) for v in rng.normal(0, 0.2, 3) + np.array([0.0, 0.4, 0.1])])
    out = run_window(encoder, head, frames, anchors)
    return dict(
        frames=[dict(image=n, anchor_cap=a) for n, a in zip(names, anchors)],
        expected=dict(
            features=[tensor_list(f) for f in out["features"]],
            gpt_output=[tensor_list(r) for r in out["gpt_output"]],
            codes=out["codes"],
            action=tensor_list(out["action"]),
            code_margins=out["margins"],
        ),
    )


def build(spec, seed):
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    encoder = Encoder(spec["encoder"]).eval()
    head = Head(encoder.model.num_features, spec["head"]).eval()
    randomise(encoder, gen)
    randomise(head, gen)
    return encoder, head


def cmd_fixtures(out_dir):
    os.makedirs(out_dir, exist_ok=True)
    rng = np.random.default_rng(17)
    cases = {}
    for seed, (name, spec) in enumerate(SMALL.items()):
        # Re-draw until every case's codes are well separated (argmax is then unambiguous).
        for attempt in range(50):
            encoder, head = build(spec, 100 * seed + attempt)
            state = np.random.default_rng(1000 * seed + attempt)
            square = [(40, 40)] * 3
            wide = [(30, 52), (30, 52), (30, 52)]
            entry = dict(
                checkpoint=f"{name}.pt",
                sidecar=sidecar(spec),
                cases=[
                    make_case(encoder, head, state, out_dir, f"{name}_square", square, 3),
                    make_case(encoder, head, state, out_dir, f"{name}_wide", wide, 3),
                    make_case(encoder, head, state, out_dir, f"{name}_short", wide[:1], 1),
                ],
            )
            margins = [m for c in entry["cases"] for m in c["expected"]["code_margins"]]
            if min(margins) > 1e-2:
                break
        torch.save(checkpoint(encoder, head, spec), os.path.join(out_dir, f"{name}.pt"))
        with open(os.path.join(out_dir, f"{name}.json"), "w") as f:
            json.dump(sidecar(spec), f, indent=1)
        cases[name] = entry
        print(f"{name}: attempt {attempt}, smallest code margin {min(margins):.4f}", file=sys.stderr)
    with open(os.path.join(out_dir, "cases.json"), "w") as f:
        json.dump(cases, f)
    # The released layout at full size: names and shapes of both state dicts (no weights).
    released = Head(2048, RELEASED_PICK)
    enc = Encoder(FULL_ENCODER)
    layout = dict(
        loss_fn=[[k, list(v.shape)] for k, v in released.state_dict().items()],
        model=[[k, list(v.shape)] for k, v in enc.state_dict().items()],
    )
    with open(os.path.join(out_dir, "released_layout.json"), "w") as f:
        json.dump(layout, f)
    print(f"released layout: {len(layout['loss_fn'])} loss_fn keys, {len(layout['model'])} model keys", file=sys.stderr)


def cmd_full(out_dir):
    os.makedirs(out_dir, exist_ok=True)
    spec = dict(encoder=FULL_ENCODER, head=RELEASED_PICK)
    encoder, head = build(spec, 7)
    torch.save(checkpoint(encoder, head, spec), os.path.join(out_dir, "full.pt"))
    rng = np.random.default_rng(7)
    case = make_case(encoder, head, rng, out_dir, "full", [(192, 256)] * 3, 3)
    with open(os.path.join(out_dir, "input.json"), "w") as f:
        json.dump(dict(frames=case["frames"]), f, indent=1)
    with open(os.path.join(out_dir, "expected.json"), "w") as f:
        json.dump(case["expected"], f)
    print(f"full-size case written to {out_dir}; code margins {case['expected']['code_margins']}", file=sys.stderr)


def timed(fn, reps):
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    return dict(p50_ms=times[len(times) // 2], p99_ms=times[min(len(times) - 1, int(len(times) * 0.99))])


def cmd_bench(reps):
    spec = dict(encoder=FULL_ENCODER, head=RELEASED_PICK)
    encoder, head = build(spec, 3)
    x3 = torch.randn(3, 3, 224, 224)
    x1 = torch.randn(1, 3, 224, 224)
    feats = torch.randn(3, 2048)
    anchors = torch.randn(3, 3)
    with torch.inference_mode():
        enc3 = timed(lambda: encoder.model(x3), reps)
        enc1 = timed(lambda: encoder.model(x1), reps)
        hd = timed(lambda: head(feats, anchors), reps)
    print(json.dumps(dict(torch=torch.__version__, threads=torch.get_num_threads(), encoder_3_frames=enc3,
                          encoder_1_frame=enc1, head=hd)))


def spec_from_state(state, meta):
    """The sizes of a flat checkpoint (`model.…`, `loss_fn.…`), as capstan reads them."""
    enc = {k[len("model.model."):]: v for k, v in state.items() if k.startswith("model.model.")}
    stages = sorted({int(k.split(".")[0][5:]) for k in enc if k.startswith("layer")})
    layers = [len({k.split(".")[1] for k in enc if k.startswith(f"layer{i}.")}) for i in stages]
    channels = [enc[f"layer{i}.0.conv1.weight"].shape[0] for i in stages]
    block = "bottleneck" if "layer1.0.conv3.weight" in enc else "basic"
    encoder = dict(name="small", block=block, layers=layers, channels=channels,
                   stem_width=enc["conv1.weight"].shape[0], image_size=int(meta.get("image_size", 224)))
    h = {k[len("loss_fn."):]: v for k, v in state.items() if k.startswith("loss_fn.")}
    gpt = "_vqbet._gpt_model."
    embed = h["_vqbet._vqvae_model.vq_layer.layers.0._codebook.embed"]

    def hidden(name):
        outs = [h[f"{name}.{3 * i}.weight"].shape[0] for i in range(10) if f"{name}.{3 * i}.weight" in h]
        return outs[:-1]

    vq = "_vqbet._map_to_cbet_preds"
    head = dict(
        gpt_input=h[gpt + "transformer.wte.weight"].shape[1], width=h[gpt + "transformer.wte.weight"].shape[0],
        layers=len({k.split(".")[4] for k in h if k.startswith(gpt + "transformer.h.")}),
        heads=int(meta.get("gpt_heads", 8)), block=h[gpt + "transformer.wpe.weight"].shape[0],
        gpt_output=h[gpt + "lm_head.weight"].shape[0], codebook=embed.shape[1],
        groups=len({k for k in h if k.startswith("_vqbet._vqvae_model.vq_layer.layers.") and k.endswith(".embed")}),
        latent=embed.shape[2], action_dim=h["_vqbet._vqvae_model.decoder.fc.weight"].shape[0],
        vqvae_hidden=h["_vqbet._vqvae_model.decoder.fc.weight"].shape[1],
        bin1_hidden=hidden(vq + "_bin1"), bin2_hidden=hidden(vq + "_bin2"), offset_hidden=hidden(vq + "_offset"),
    )
    return dict(encoder=encoder, head=head), enc, h


def cmd_predict(weights, window_path, out):
    from safetensors import safe_open
    from safetensors.torch import load_file

    state = load_file(weights)
    with safe_open(weights, framework="pt") as f:
        meta = f.metadata() or {}
    spec, enc_state, head_state = spec_from_state(state, meta)
    encoder = Encoder(spec["encoder"]).eval()
    head = Head(encoder.model.num_features, spec["head"]).eval()
    encoder.model.load_state_dict(enc_state, strict=True)
    head.load_state_dict(head_state, strict=True)
    window = json.load(open(window_path))
    base = os.path.dirname(os.path.abspath(window_path))
    frames = [np.array(Image.open(os.path.join(base, f["image"])).convert("RGB")) for f in window["frames"]]
    anchors = [f["anchor_cap"] for f in window["frames"]]
    result = run_window(encoder, head, frames, anchors)
    report = dict(codes=result["codes"], action=tensor_list(result["action"]), code_margins=result["margins"])
    print(json.dumps(report))
    if out:
        json.dump(report, open(out, "w"))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("fixtures").add_argument("out_dir")
    sub.add_parser("full").add_argument("out_dir")
    pr = sub.add_parser("predict")
    pr.add_argument("weights")
    pr.add_argument("window")
    pr.add_argument("--json")
    b = sub.add_parser("bench")
    b.add_argument("--reps", type=int, default=20)
    args = p.parse_args()
    if args.cmd == "fixtures":
        cmd_fixtures(args.out_dir)
    elif args.cmd == "full":
        cmd_full(args.out_dir)
    elif args.cmd == "predict":
        cmd_predict(args.weights, args.window, args.json)
    else:
        cmd_bench(args.reps)


if __name__ == "__main__":
    main()

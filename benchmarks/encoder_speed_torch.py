"""The VIRL model of virl/src in plain torch eager, timed like virl/examples/encoder_speed.rs.

Same architecture, shapes and parameter count as the candle model of a VirlConfig (`--config`:
the JSON that `virl/examples/encoder_speed.rs --preset NAME --print-config` prints for a preset of
virl/src/config.rs), same synthetic frames (agent, 3 debris, goal), same
measurements: (a) inference, embeddings of a batch of frames; (b) one pretraining step
(forward, backward, torch.optim.Adam with coupled weight decay, like virl::Adam) on the preset's
batch. Warm-up 1 iteration, then the median of K. Prints one JSON line.

  - ResNet in torchvision's layout (BasicBlock), BatchNorm in eval mode (frozen statistics,
    trainable affine), as virl's FrozenBatchNorm2d; 3x3/2 max-pool stem, global average pool.
  - Graph transformer: torch_geometric's TransformerConv in dense form over the complete graph
    without self loops (edge features added to keys and values, root weight, heads concatenated),
    ReLU between layers, masked mean pooling, Linear head. The edge terms are computed directly,
    not folded as in virl/src/transformer_conv.rs (same parameters, same result).
  - Decoder: Linear + ReLU -> (c, s, s), nearest 2x upsampling + 3x3 conv + ReLU stages,
    3x3 conv, sigmoid; MSE to the target average-pooled to the decoder's size.
  - TCC: deterministic regression_mse over all ordered pairs of videos (virl/src/tcc.rs).

Usage: cargo run --release -p virl --example encoder_speed -- --preset small --print-config > small.json
       .venv/bin/python benchmarks/encoder_speed_torch.py --config small.json --preset small \
           --frames 64 --iters 5 --threads 2 [--expect-params N]
"""

import argparse
import ctypes
import json
import math
import statistics
import time

import torch
import torch.nn.functional as F
from torch import nn


def model_params(doc: dict) -> dict:
    """The knobs this script uses, read from encoder_speed's `--print-config` JSON: the preset's
    VirlConfig (virl/src/methods/virl.rs) and TrainSchedule (virl/src/training/schedule.rs)."""
    cfg, schedule = doc["config"], doc["schedule"]
    if cfg["graph"]["edge_dim"] != 1 or not cfg["graph"]["concat"] or not cfg["graph"]["root_weight"]:
        raise SystemExit("only edge_dim 1 with concatenated heads and a root weight is modelled here")
    return dict(
        image=cfg["image_size_px"],
        stem=cfg["resnet"]["stem_width"],
        widths=cfg["resnet"]["widths"],
        blocks=cfg["resnet"]["blocks"],
        layers=cfg["graph"]["layers"],
        heads=cfg["graph"]["heads"],
        head_dim=cfg["graph"]["head_dim"],
        emb=cfg["graph"]["embedding_dim"],
        target=cfg["decoder"]["target_size_px"],
        channels=cfg["decoder"]["channels"],
        lambda_rec=cfg["objective"]["reconstruction_weight"],
        batch_videos=schedule["batch_videos"],
        frames_per_video=cfg["objective"]["sampler"]["frames_per_video"],
        lr=schedule["learning_rate"],
        wd=schedule["weight_decay"],
    )


OBJECTS = 5  # agent, 3 debris, goal
EDGE_DIM = 1


class BasicBlock(nn.Module):
    """torchvision's BasicBlock."""

    def __init__(self, c_in, c_out, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.downsample = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(
                nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out)
            )

    def forward(self, x):
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        identity = x if self.downsample is None else self.downsample(x)
        return F.relu(out + identity)


class ResNet(nn.Module):
    """torchvision's ResNet layout without fc: (n, 3, h, w) -> (n, widths[-1])."""

    def __init__(self, stem, widths, blocks):
        super().__init__()
        self.conv1 = nn.Conv2d(3, stem, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(stem)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        layers, c_in = [], stem
        for i, (w, nb) in enumerate(zip(widths, blocks, strict=True)):
            stage = []
            for b in range(nb):
                stage.append(BasicBlock(c_in, w, (1 if i == 0 else 2) if b == 0 else 1))
                c_in = w
            layers.append(nn.Sequential(*stage))
        self.layers = nn.ModuleList(layers)

    def forward(self, x):
        x = self.maxpool(F.relu(self.bn1(self.conv1(x))))
        for layer in self.layers:
            x = layer(x)
        return x.mean(dim=(2, 3))


class DenseTransformerConv(nn.Module):
    """torch_geometric TransformerConv (beta=False, concat=True, root_weight=True), dense."""

    def __init__(self, d_in, heads, head_dim, edge_dim):
        super().__init__()
        hc = heads * head_dim
        self.heads, self.head_dim = heads, head_dim
        self.lin_query = nn.Linear(d_in, hc)
        self.lin_key = nn.Linear(d_in, hc)
        self.lin_value = nn.Linear(d_in, hc)
        self.lin_edge = nn.Linear(edge_dim, hc, bias=False)
        self.lin_skip = nn.Linear(d_in, hc)

    def forward(self, x, edge_attr, adj):
        # x (b, n, d), edge_attr (b, n, n, e) with [g, i, j] the edge j -> i, adj (b, n, n)
        b, n, _ = x.shape
        h, c = self.heads, self.head_dim
        q = self.lin_query(x).view(b, n, 1, h, c)
        k = self.lin_key(x).view(b, 1, n, h, c)
        v = self.lin_value(x).view(b, 1, n, h, c)
        e = self.lin_edge(edge_attr).view(b, n, n, h, c)
        # (b, n, n, h): q_i . (k_j + e_ij) / sqrt(c)
        logits = (q * (k + e)).sum(-1) / math.sqrt(c)
        mask = adj.unsqueeze(-1)
        alpha = torch.softmax(logits.masked_fill(mask == 0, -1e9), dim=2) * mask
        out = (alpha.unsqueeze(-1) * (v + e)).sum(2)  # (b, n, h, c)
        return out.reshape(b, n, h * c) + self.lin_skip(x)


class Encoder(nn.Module):
    def __init__(self, p):
        super().__init__()
        self.resnet = ResNet(p["stem"], p["widths"], p["blocks"])
        self.feature_dim = p["widths"][-1]
        convs, d = [], self.feature_dim
        for _ in range(p["layers"]):
            convs.append(DenseTransformerConv(d, p["heads"], p["head_dim"], EDGE_DIM))
            d = p["heads"] * p["head_dim"]
        self.layers = nn.ModuleList(convs)
        self.head = nn.Linear(d, p["emb"])

    def node_features(self, g):
        feats = self.resnet(g["node_images"])  # (total, f)
        feats = torch.cat([feats, feats.new_zeros(1, self.feature_dim)], 0)
        b, n = g["node_mask"].shape
        return feats.index_select(0, g["node_index"]).view(b, n, self.feature_dim)

    def forward(self, g):
        x = self.node_features(g)
        mask = g["node_mask"]
        n = mask.shape[1]
        eye = torch.eye(n, dtype=mask.dtype)
        adj = mask.unsqueeze(2) * mask.unsqueeze(1) * (1 - eye)
        for i, conv in enumerate(self.layers):
            x = conv(x, g["edge_attr"], adj)
            if i + 1 < len(self.layers):
                x = F.relu(x)
        pooled = (x * mask.unsqueeze(2)).sum(1) / mask.sum(1, keepdim=True)
        return self.head(pooled)


class Decoder(nn.Module):
    def __init__(self, p):
        super().__init__()
        ch = p["channels"]
        self.c0, self.s = ch[0], p["target"] >> len(ch)
        self.fc = nn.Linear(p["emb"], ch[0] * self.s * self.s)
        self.stages = nn.ModuleList(
            nn.Conv2d(c, ch[k + 1] if k + 1 < len(ch) else c, 3, 1, 1) for k, c in enumerate(ch)
        )
        self.out = nn.Conv2d(ch[-1], 3, 3, 1, 1)

    def forward(self, emb):
        x = F.relu(self.fc(emb)).view(-1, self.c0, self.s, self.s)
        for conv in self.stages:
            x = F.relu(conv(F.interpolate(x, scale_factor=2, mode="nearest")))
        return torch.sigmoid(self.out(x))


def tcc_loss(embs, steps, seq_lens):
    """Deterministic TCC, regression_mse, normalised times, temperature 1 (virl/src/tcc.rs)."""
    b, t, d = embs.shape
    e_i = embs.unsqueeze(1).expand(b, b, t, d)
    e_j = embs.unsqueeze(0).expand(b, b, t, d)

    def sim(x, y):  # (.., t, d), (.., t, d) -> (.., t, t)
        return -((x.unsqueeze(-2) - y.unsqueeze(-3)) ** 2).sum(-1) / d

    alpha = torch.softmax(sim(e_i, e_j), -1)
    nn_ = alpha @ e_j
    logits = sim(nn_, e_i).reshape(b * b, t, t)
    pairs = [i * b + j for i in range(b) for j in range(b) if i != j]
    logits = logits[torch.tensor(pairs)]
    times = (steps / seq_lens.unsqueeze(1))[torch.tensor([q // b for q in pairs])]
    pred = (torch.softmax(logits, -1) @ times.unsqueeze(2)).squeeze(2)
    return ((times - pred) ** 2).mean()


class Model(nn.Module):
    def __init__(self, p):
        super().__init__()
        self.encoder = Encoder(p)
        self.decoder = Decoder(p)
        self.lambda_rec = p["lambda_rec"]
        self.pool = p["image"] // p["target"]

    def pretrain_loss(self, g, steps, seq_lens):
        b, t = steps.shape
        emb = self.encoder(g)
        tcc = tcc_loss(emb.view(b, t, -1), steps, seq_lens)
        target = g["targets"]
        if self.pool > 1:
            target = F.avg_pool2d(target, self.pool)
        rec = F.mse_loss(self.decoder(emb), target)
        return tcc + self.lambda_rec * rec


def scene(size, phase):
    """The synthetic frame of encoder_speed.rs: (h, w, 3) uint8 and boxes (class, xyxy)."""
    s = float(size)
    frame = torch.full((size, size, 3), 40, dtype=torch.uint8)
    x = 0.1 * s + phase * 0.55 * s
    objects = [
        ("agent", [x, 0.4 * s, x + 0.15 * s, 0.55 * s], [220, 30, 30]),
        ("debris", [x + 0.16 * s, 0.25 * s, x + 0.26 * s, 0.35 * s], [30, 200, 30]),
        ("debris", [x + 0.16 * s, 0.42 * s, x + 0.26 * s, 0.52 * s], [200, 200, 30]),
        ("debris", [x + 0.16 * s, 0.6 * s, x + 0.26 * s, 0.7 * s], [200, 30, 200]),
        ("goal", [0.8 * s, 0.0, s, s], [30, 30, 200]),
    ]
    for _, b, rgb in objects:
        frame[int(b[1]) : min(int(b[3]), size), int(b[0]) : min(int(b[2]), size)] = torch.tensor(
            rgb, dtype=torch.uint8
        )
    return frame, [(c, b) for c, b, _ in objects]


def graphify(frames):
    """virl's Graphify + GraphBatch: masked frames per object, centre distances, targets."""
    images, targets, edges = [], [], []
    for frame, boxes in frames:
        h, w, _ = frame.shape
        img = frame.permute(2, 0, 1).float() / 255.0
        target = torch.zeros_like(img)
        centres = []
        for cls, (x1, y1, x2, y2) in boxes:
            r0, r1 = max(math.floor(y1), 0), min(math.ceil(y2), h)
            c0, c1 = max(math.floor(x1), 0), min(math.ceil(x2), w)
            node = torch.zeros_like(img)
            node[:, r0:r1, c0:c1] = img[:, r0:r1, c0:c1]
            images.append(node)
            if cls != "agent":
                target[:, r0:r1, c0:c1] = img[:, r0:r1, c0:c1]
            centres.append([(x1 + x2) / 2 / w, (y1 + y2) / 2 / h])
        c = torch.tensor(centres)
        edges.append(torch.cdist(c, c))
        targets.append(target)
    b, n = len(frames), len(frames[0][1])
    return {
        "node_images": torch.stack(images),
        "node_index": torch.arange(b * n),
        "node_mask": torch.ones(b, n),
        "edge_attr": torch.stack(edges).unsqueeze(-1),
        "targets": torch.stack(targets),
    }


def timed(iters, fn):
    fn()
    times = []
    for _ in range(iters):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median_high(times)


def peak_rss_mib():
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return round(int(line.split()[1]) / 1024)
    except OSError:
        pass
    return None


def keep_freed_heap_memory() -> bool:
    """The same glibc settings as ``virl::keep_freed_heap_memory`` (M_MMAP_THRESHOLD 32 MiB,
    M_TRIM_THRESHOLD at its maximum, M_MMAP_MAX 0: freed memory stays in the heap, larger
    blocks included; M_ARENA_MAX 1: every thread allocates from the main arena), so both sides
    allocate alike. False off glibc."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_threshold, m_mmap_max, m_arena_max = -1, -3, -4, -8
    return (
        bool(libc.mallopt(m_mmap_threshold, 32 << 20))
        and bool(libc.mallopt(m_trim_threshold, 2**31 - 1))
        and bool(libc.mallopt(m_mmap_max, 0))
        and bool(libc.mallopt(m_arena_max, 1))
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--config", required=True, help="config + schedule JSON file (encoder_speed --print-config)"
    )
    ap.add_argument("--preset", default="custom", help="label for the output")
    ap.add_argument("--frames", type=int, default=64, help="inference batch (frames)")
    ap.add_argument("--iters", type=int, default=5, help="timed iterations after 1 warm-up")
    ap.add_argument("--train-iters", type=int, help="timed training steps (default: --iters)")
    ap.add_argument("--batch-videos", type=int, help="default: the preset's")
    ap.add_argument("--frames-per-video", type=int, help="default: the preset's")
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    ap.add_argument("--expect-params", type=int, help="fail unless the parameter count is this")
    ap.add_argument("--no-infer", action="store_true")
    ap.add_argument("--no-train", action="store_true")
    ap.add_argument(
        "--trim-heap",
        action="store_true",
        help="leave glibc's heap trimming on (the default keeps freed memory, as the virl tool does)",
    )
    a = ap.parse_args()
    heap_kept = False if a.trim_heap else keep_freed_heap_memory()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    with open(a.config) as f:
        p = model_params(json.load(f))
    size = p["image"]
    model = Model(p).eval()  # eval: BatchNorm uses (frozen) running statistics
    params = sum(t.numel() for t in model.parameters())
    buffers = sum(t.numel() for k, t in model.named_buffers() if "num_batches_tracked" not in k)
    out = {
        "impl": "torch",
        "torch": torch.__version__,
        # the widest SIMD torch's CPU kernels use here (e.g. AVX2, AVX512): on an AVX-512 machine
        # torch uses it and candle's gemm, built for AVX2 (virl/README.md, candle notes), does not
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "preset": a.preset,
        "image_size_px": size,
        "objects": OBJECTS,
        "threads": torch.get_num_threads(),
        "params": params,
        "encoder_params": sum(t.numel() for t in model.encoder.parameters()),
        "buffers": buffers,
        "iters": a.iters,
    }
    if a.expect_params is not None and params != a.expect_params:
        raise SystemExit(f"parameter count {params} != expected {a.expect_params}")

    if not a.no_infer:
        n = a.frames
        scenes = [scene(size, k / (max(n, 2) - 1)) for k in range(n)]
        graphify_s = timed(a.iters, lambda: graphify(scenes))
        g = graphify(scenes)
        with torch.inference_mode():
            embed_s = timed(a.iters, lambda: model.encoder(g).sum().item())
            resnet_s = timed(a.iters, lambda: model.encoder.node_features(g))
        out["infer"] = {
            "frames": n,
            "node_images": n * OBJECTS,
            "embed_s": round(embed_s, 4),
            "frames_per_s": round(n / embed_s, 1),
            "node_images_per_s": round(n * OBJECTS / embed_s, 1),
            "resnet_s": round(resnet_s, 4),
            "graphify_s": round(graphify_s, 4),
            "graphify_frames_per_s": round(n / graphify_s, 1),
        }

    if not a.no_train:
        b = a.batch_videos or p["batch_videos"]
        t = a.frames_per_video or p["frames_per_video"]
        iters = a.train_iters or a.iters
        lens = [60 + 10 * v for v in range(b)]
        steps = [[min(k * (ln - 1) // max(t - 1, 1), ln - 1) for k in range(t)] for ln in lens]
        start = time.perf_counter()
        g = graphify([scene(size, k / (lens[v] - 1)) for v in range(b) for k in steps[v]])
        steps_t = torch.tensor(steps, dtype=torch.float32)
        lens_t = torch.tensor(lens, dtype=torch.float32)
        graphify_s = time.perf_counter() - start
        opt = torch.optim.Adam(model.parameters(), lr=p["lr"], weight_decay=p["wd"])
        fwd, bwd, upd, total = [], [], [], []
        loss = None
        for i in range(iters + 1):
            t0 = time.perf_counter()
            opt.zero_grad(set_to_none=True)
            loss = model.pretrain_loss(g, steps_t, lens_t)
            t1 = time.perf_counter()
            loss.backward()
            t2 = time.perf_counter()
            opt.step()
            loss_v = loss.item()
            t3 = time.perf_counter()
            if i > 0:
                fwd.append(t1 - t0)
                bwd.append(t2 - t1)
                upd.append(t3 - t2)
                total.append(t3 - t0)
        step_s = statistics.median_high(total)
        frames = b * t
        out["train"] = {
            "batch_videos": b,
            "frames_per_video": t,
            "frames": frames,
            "node_images": frames * OBJECTS,
            "iters": iters,
            "step_s": round(step_s, 4),
            "frames_per_s": round(frames / step_s, 2),
            "node_images_per_s": round(frames * OBJECTS / step_s, 1),
            "forward_s": round(statistics.median_high(fwd), 4),
            "backward_s": round(statistics.median_high(bwd), 4),
            "optimizer_s": round(statistics.median_high(upd), 4),
            "graphify_s": round(graphify_s, 4),
            "loss": loss_v,
        }
    out["peak_rss_mib"] = peak_rss_mib()
    out["heap_kept"] = heap_kept
    print(json.dumps(out, sort_keys=True))


if __name__ == "__main__":
    main()

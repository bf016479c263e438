"""PyTorch twin of our burn VGGT, for side-by-side benchmarks (`train bench --what vggt-torch`).

Written by us from ../shared/specs/vggt.md (the same description our Rust code follows); it is
not the upstream code. It loads upstream-named weights, so `--check FIXTURE_DIR` compares it with
a `vggt_*` parity fixture before any timing is trusted.

    python scripts/torch_vggt.py --check $R2E_FIXTURES/vggt_A
    python scripts/torch_vggt.py --bench mid --threads 2      # one JSON line: fwd / fwd+bwd ms
    python scripts/torch_vggt.py --parts mid                  # forward ms per part
    python scripts/torch_vggt.py --train-step mid             # one training step (AdamW)
"""
import argparse, json, math, os, resource, sys, time
import torch
import torch.nn as nn
import torch.nn.functional as F

# `--device cuda` (or R2E_TORCH_DEVICE=cuda, as scripts/gpu_check.sh sets it): every tensor and
# parameter is made on that device (torch's default device), and each timestamp waits for the
# device's queued work, so a GPU time is the work's and not its launch's.
DEVICE = os.environ.get("R2E_TORCH_DEVICE", "cpu")


def now():
    if DEVICE.startswith("cuda"):
        torch.cuda.synchronize()
    return time.perf_counter()


def use_device(dev):
    global DEVICE
    DEVICE = dev
    torch.set_default_device(dev)



def presets(name):
    """A preset name, or a fixture directory (its config.json)."""
    if os.path.isdir(name):
        return from_fixture(json.load(open(os.path.join(name, "config.json"))))
    if name == "tiny":
        return dict(dim=64, depth=2, heads=4, regs=2, dino=dict(dim=64, depth=2, heads=4, regs=2, grid=4),
                    cam=dict(depth=2, heads=4), dpt=dict(features=16, oc=[8, 16, 32, 32], idx=[0, 0, 1, 1]))
    if name == "mid":
        return dict(dim=384, depth=12, heads=6, regs=4, dino=dict(dim=384, depth=12, heads=6, regs=4, grid=37),
                    cam=dict(depth=4, heads=6), dpt=dict(features=64, oc=[48, 96, 192, 384], idx=[2, 5, 8, 11]))
    if name == "vggt_1b":
        return dict(dim=1024, depth=24, heads=16, regs=4, dino=dict(dim=1024, depth=24, heads=16, regs=4, grid=37),
                    cam=dict(depth=4, heads=16), dpt=dict(features=256, oc=[256, 512, 1024, 1024], idx=[4, 11, 17, 23]))
    raise SystemExit(f"unknown preset {name}")


def from_fixture(cfg):
    a, d, c, h = cfg["aggregator"], cfg["dino_patch_embed"], cfg["camera_head"], cfg["depth_head"]
    return dict(dim=a["embed_dim"], depth=a["depth"], heads=a["num_heads"], regs=a["num_register_tokens"],
                dino=dict(dim=d["embed_dim"], depth=d["depth"], heads=d["num_heads"], regs=d["num_register_tokens"], grid=d["pos_embed_grid"][0]),
                cam=dict(depth=c["trunk_depth"], heads=c["num_heads"]),
                dpt=dict(features=h["features"], oc=h["out_channels"], idx=h["intermediate_layer_idx"]))


class Attn(nn.Module):
    def __init__(s, dim, heads, qk_norm):
        super().__init__()
        s.h = heads
        s.qkv, s.proj = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim)
        if qk_norm:
            s.q_norm, s.k_norm = nn.LayerNorm(dim // heads, eps=1e-5), nn.LayerNorm(dim // heads, eps=1e-5)
        else:
            s.q_norm = s.k_norm = None

    def forward(s, x, rope=None):
        b, n, c = x.shape
        q, k, v = s.qkv(x).reshape(b, n, 3, s.h, c // s.h).permute(2, 0, 3, 1, 4)
        if s.q_norm is not None:
            q, k = s.q_norm(q), s.k_norm(k)
        if rope is not None:
            q, k = rot(q, *rope), rot(k, *rope)
        o = F.scaled_dot_product_attention(q, k, v)
        return s.proj(o.transpose(1, 2).reshape(b, n, c))


def rot(x, cos, sin):
    a, b, c, d = x.chunk(4, dim=-1)
    return x * cos + torch.cat([-b, a, -d, c], -1) * sin


def rope_tables(pos, hd, freq):
    d = hd // 2
    inv = 1.0 / freq ** (torch.arange(0, d, 2, dtype=torch.float64) / d)
    parts = []
    for p in (pos[:, 0], pos[:, 1]):
        ang = p[:, None].double() * inv[None]
        parts.append(torch.cat([ang, ang], -1))
    ang = torch.cat(parts, -1)
    return ang.cos().float()[None, None], ang.sin().float()[None, None]


class Mlp(nn.Module):
    def __init__(s, i, h, o=None):
        super().__init__()
        s.fc1, s.fc2 = nn.Linear(i, h), nn.Linear(h, o or i)

    def forward(s, x):
        return s.fc2(F.gelu(s.fc1(x)))


class LS(nn.Module):
    def __init__(s, dim):
        super().__init__()
        s.gamma = nn.Parameter(torch.ones(dim))


class Block(nn.Module):
    def __init__(s, dim, heads, eps, qk_norm=False, ls=True):
        super().__init__()
        s.norm1, s.norm2 = nn.LayerNorm(dim, eps=eps), nn.LayerNorm(dim, eps=eps)
        s.attn, s.mlp = Attn(dim, heads, qk_norm), Mlp(dim, 4 * dim)
        s.ls1, s.ls2 = (LS(dim), LS(dim)) if ls else (None, None)

    def forward(s, x, rope=None):
        x = x + s.attn(s.norm1(x), rope) * s.ls1.gamma
        return x + s.mlp(s.norm2(x)) * s.ls2.gamma


class PE(nn.Module):
    def __init__(s, dim):
        super().__init__()
        s.proj = nn.Conv2d(3, dim, 14, 14)


class Dino(nn.Module):
    def __init__(s, c):
        super().__init__()
        d = c["dim"]
        s.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        s.pos_embed = nn.Parameter(torch.zeros(1, 1 + c["grid"] ** 2, d))
        s.register_tokens = nn.Parameter(torch.zeros(1, c["regs"], d))
        s.mask_token = nn.Parameter(torch.zeros(1, d))
        s.patch_embed = PE(d)
        s.blocks = nn.ModuleList([Block(d, c["heads"], 1e-6) for _ in range(c["depth"])])
        s.norm = nn.LayerNorm(d, eps=1e-6)
        s.regs = c["regs"]

    def forward(s, x):
        n, _, H, W = x.shape
        h, w = H // 14, W // 14
        x = s.patch_embed.proj(x).flatten(2).transpose(1, 2)
        pe = s.pos_embed
        g = int(round(math.sqrt(pe.shape[1] - 1)))
        if (h, w) != (g, g):
            grid = pe[:, 1:].reshape(1, g, g, -1).permute(0, 3, 1, 2)
            grid = F.interpolate(grid, size=(h, w), mode="bicubic", antialias=True)
            pe = torch.cat([pe[:, :1], grid.permute(0, 2, 3, 1).reshape(1, h * w, -1)], 1)
        x = torch.cat([s.cls_token.expand(n, -1, -1), x], 1) + pe
        x = torch.cat([x[:, :1], s.register_tokens.expand(n, -1, -1), x[:, 1:]], 1)
        for b in s.blocks:
            x = b(x)
        return s.norm(x)[:, 1 + s.regs:]


class Aggregator(nn.Module):
    def __init__(s, c):
        super().__init__()
        d = c["dim"]
        s.camera_token = nn.Parameter(torch.zeros(1, 2, 1, d))
        s.register_token = nn.Parameter(torch.zeros(1, 2, c["regs"], d))
        s.patch_embed = Dino(c["dino"])
        s.frame_blocks = nn.ModuleList([Block(d, c["heads"], 1e-5, True) for _ in range(c["depth"])])
        s.global_blocks = nn.ModuleList([Block(d, c["heads"], 1e-5, True) for _ in range(c["depth"])])
        s.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 1, 3, 1, 1), persistent=False)
        s.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 1, 3, 1, 1), persistent=False)
        s.heads, s.regs = c["heads"], c["regs"]

    def forward(s, images):
        B, S, _, H, W = images.shape
        x = ((images - s.mean) / s.std).reshape(B * S, 3, H, W)
        p = s.patch_embed(x)
        C = p.shape[-1]

        def fr(t):
            return torch.cat([t[:, :1].expand(B, 1, -1, -1), t[:, 1:].expand(B, S - 1, -1, -1)], 1).reshape(B * S, -1, C)

        x = torch.cat([fr(s.camera_token), fr(s.register_token), p], 1)
        P = x.shape[1]
        h, w = H // 14, W // 14
        yy, xx = torch.meshgrid(torch.arange(h) + 1, torch.arange(w) + 1, indexing="ij")
        pos = torch.cat([torch.zeros(1 + s.regs, 2, dtype=torch.long), torch.stack([yy.flatten(), xx.flatten()], 1)], 0)
        rf = rope_tables(pos, C // s.heads, 100.0)
        rg = rope_tables(pos.repeat(S, 1), C // s.heads, 100.0)
        out = []
        for fb, gb in zip(s.frame_blocks, s.global_blocks):
            f = fb(x.reshape(B * S, P, C), rf)
            g = gb(f.reshape(B, S * P, C), rg)
            out.append(torch.cat([f.reshape(B, S, P, C), g.reshape(B, S, P, C)], -1))
            x = g
        return out, 1 + s.regs


class CameraHead(nn.Module):
    def __init__(s, d, c):
        super().__init__()
        s.trunk = nn.Sequential(*[Block(d, c["heads"], 1e-5) for _ in range(c["depth"])])
        s.token_norm, s.trunk_norm = nn.LayerNorm(d), nn.LayerNorm(d)
        s.empty_pose_tokens = nn.Parameter(torch.zeros(1, 1, 9))
        s.embed_pose = nn.Linear(9, d)
        s.poseLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(d, 3 * d))
        s.adaln_norm = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        s.pose_branch = Mlp(d, d // 2, 9)

    def forward(s, tokens):
        t = s.token_norm(tokens[:, :, 0])
        B, S, _ = t.shape
        pred, out = None, []
        for _ in range(4):
            inp = s.embed_pose(s.empty_pose_tokens.expand(B, S, -1) if pred is None else pred.detach())
            shift, scale, gate = s.poseLN_modulation(inp).chunk(3, -1)
            h = gate * (s.adaln_norm(t) * (1 + scale) + shift) + t
            delta = s.pose_branch(s.trunk_norm(s.trunk(h)))
            pred = delta if pred is None else pred + delta
            out.append(torch.cat([pred[..., :7], F.relu(pred[..., 7:])], -1))
        return out


def conv(i, o, k, st=1, bias=True):
    return nn.Conv2d(i, o, k, st, k // 2, bias=bias)


class RCU(nn.Module):
    def __init__(s, f):
        super().__init__()
        s.conv1, s.conv2 = conv(f, f, 3), conv(f, f, 3)

    def forward(s, x):
        r = F.relu(x)  # the in-place ReLU: the skip adds the rectified input
        return s.conv2(F.relu(s.conv1(r))) + r


class FFB(nn.Module):
    def __init__(s, f, res1=True):
        super().__init__()
        s.resConfUnit1 = RCU(f) if res1 else None
        s.resConfUnit2, s.out_conv = RCU(f), conv(f, f, 1)

    def forward(s, x, skip=None, size=None):
        if skip is not None:
            x = x + s.resConfUnit1(skip)
        x = s.resConfUnit2(x)
        size = size or (2 * x.shape[2], 2 * x.shape[3])
        return s.out_conv(F.interpolate(x, size=size, mode="bilinear", align_corners=True))


def pos2d(x, W, H):
    n, c, h, w = x.shape
    ar = W / H
    diag = math.sqrt(ar * ar + 1)
    sx, sy = ar / diag, 1 / diag
    xs = torch.linspace(-sx * (w - 1) / w, sx * (w - 1) / w, w, dtype=torch.float64)
    ys = torch.linspace(-sy * (h - 1) / h, sy * (h - 1) / h, h, dtype=torch.float64)
    half, q = c // 2, c // 4
    om = 1.0 / 100.0 ** (torch.arange(q, dtype=torch.float64) / (half / 2))
    ex = (xs[:, None] * om[None])  # [w,q]
    ey = (ys[:, None] * om[None])
    e = torch.zeros(c, h, w, dtype=torch.float64)
    e[:q] = ex.sin().T[:, None, :]
    e[q:half] = ex.cos().T[:, None, :]
    e[half:half + q] = ey.sin().T[:, :, None]
    e[half + q:] = ey.cos().T[:, :, None]
    return x + 0.1 * e.float()[None]


class DPT(nn.Module):
    def __init__(s, dim_in, out_dim, act, c):
        super().__init__()
        f, oc = c["features"], c["oc"]
        s.idx, s.inv_log = c["idx"], act == "inv_log"
        s.norm = nn.LayerNorm(dim_in)
        s.projects = nn.ModuleList([nn.Conv2d(dim_in, o, 1) for o in oc])
        s.resize_layers = nn.ModuleList([nn.ConvTranspose2d(oc[0], oc[0], 4, 4), nn.ConvTranspose2d(oc[1], oc[1], 2, 2), nn.Identity(), conv(oc[3], oc[3], 3, 2)])
        sc = nn.Module()
        for i, o in enumerate(oc):
            setattr(sc, f"layer{i + 1}_rn", conv(o, f, 3, bias=False))
        sc.refinenet1, sc.refinenet2, sc.refinenet3, sc.refinenet4 = FFB(f), FFB(f), FFB(f), FFB(f, False)
        sc.output_conv1 = conv(f, f // 2, 3)
        sc.output_conv2 = nn.Sequential(conv(f // 2, 32, 3), nn.ReLU(), conv(32, out_dim, 1))
        s.scratch = sc

    def forward(s, toks, H, W, ps):
        B, S, P, C = toks[0].shape
        h, w = H // 14, W // 14
        lv = []
        for i, l in enumerate(s.idx):
            x = s.norm(toks[l][:, :, ps:].reshape(B * S, h * w, C)).transpose(1, 2).reshape(B * S, C, h, w)
            lv.append(s.resize_layers[i](pos2d(s.projects[i](x), W, H)))
        sc = s.scratch
        l1, l2, l3, l4 = sc.layer1_rn(lv[0]), sc.layer2_rn(lv[1]), sc.layer3_rn(lv[2]), sc.layer4_rn(lv[3])
        o = sc.refinenet4(l4, size=l3.shape[2:])
        o = sc.refinenet3(o, l3, l2.shape[2:])
        o = sc.refinenet2(o, l2, l1.shape[2:])
        o = sc.refinenet1(o, l1)
        o = sc.output_conv1(o)
        o = pos2d(F.interpolate(o, size=(h * 14, w * 14), mode="bilinear", align_corners=True), W, H)
        o = sc.output_conv2(o).permute(0, 2, 3, 1)
        xyz = o[..., :-1]
        xyz = torch.sign(xyz) * torch.expm1(xyz.abs()) if s.inv_log else torch.exp(xyz)
        conf = 1 + o[..., -1].exp()
        return xyz.reshape(B, S, H, W, -1), conf.reshape(B, S, H, W)


class VGGT(nn.Module):
    def __init__(s, c):
        super().__init__()
        s.aggregator = Aggregator(c)
        s.camera_head = CameraHead(2 * c["dim"], c["cam"])
        s.depth_head = DPT(2 * c["dim"], 2, "exp", c["dpt"])
        s.point_head = DPT(2 * c["dim"], 4, "inv_log", c["dpt"])

    def forward(s, images):
        H, W = images.shape[-2:]
        toks, ps = s.aggregator(images)
        pose = s.camera_head(toks[-1])
        depth, dconf = s.depth_head(toks, H, W, ps)
        pts, pconf = s.point_head(toks, H, W, ps)
        return dict(pose_enc_list=pose, depth=depth, depth_conf=dconf, world_points=pts, world_points_conf=pconf)


def load(model, path):
    from safetensors.torch import load_file
    sd = load_file(path)
    missing, unused = model.load_state_dict(sd, strict=False)
    if missing or unused:
        raise SystemExit(f"{path}: missing {missing[:8]} unused {unused[:8]}")


def check(fx):
    from safetensors.torch import load_file
    cfg = json.load(open(os.path.join(fx, "config.json")))
    m = VGGT(from_fixture(cfg)).eval()
    load(m, os.path.join(fx, "weights.safetensors"))
    img = load_file(os.path.join(fx, "inputs.safetensors"))["images"][None].to(DEVICE)
    ref = load_file(os.path.join(fx, "outputs.safetensors"))
    with torch.no_grad():
        o = m(img)
    worst = 0.0
    for k, got in [("pose_enc", o["pose_enc_list"][-1]), ("depth", o["depth"]), ("depth_conf", o["depth_conf"]), ("world_points", o["world_points"]), ("world_points_conf", o["world_points_conf"])]:
        r = ref[k].to(got.device)
        e = ((got - r).abs().max() / r.abs().max()).item()
        worst = max(worst, e)
        print(f"{k}: max abs err / max |ref| = {e:.2e}")
    if worst > 1e-4:
        raise SystemExit(f"twin does not match {fx}: {worst:.2e}")


def peak_mib():
    """Peak memory: the process's resident set on a CPU, the allocator's peak on a GPU."""
    if DEVICE.startswith("cuda"):
        return torch.cuda.max_memory_allocated() / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench(name, views, h, w, reps, backward):
    torch.manual_seed(0)
    m = VGGT(presets(name))
    x = torch.rand(1, views, 3, h, w)
    rows = {}
    with torch.no_grad():
        m.eval()
        m(x)
        t = []
        for _ in range(reps):
            t0 = now(); m(x); t.append(now() - t0)
        rows["fwd_ms"] = 1e3 * sorted(t)[len(t) // 2]
    if backward:
        m.train()
        t = []
        for _ in range(max(1, reps - 1) + 1):
            t0 = now()
            o = m(x)
            (o["depth"].mean() + o["pose_enc_list"][-1].mean()).backward()
            t.append(now() - t0)
            m.zero_grad(set_to_none=True)
        t = t[1:]
        rows["fwd_bwd_ms"] = 1e3 * sorted(t)[len(t) // 2]
    rows["peak_mib"] = peak_mib()
    print(json.dumps(dict(config=name, views=views, h=h, w=w, threads=torch.get_num_threads(), torch=torch.__version__, **rows)), flush=True)


def train_step(name, views, h, w, reps):
    """One training step (forward, the released hybrid objective, backward, AdamW) on a batch of
    one simulated sample with every pixel valid, as `train bench --what recon-step` runs ours;
    also the median ms of each phase."""
    from torch_hybrid_loss import hybrid
    torch.manual_seed(0)
    m = VGGT(presets(name)).train()
    opt = torch.optim.AdamW(m.parameters(), lr=1e-5, eps=1e-8, weight_decay=0.01)
    x = torch.rand(1, views, 3, h, w)
    gd = torch.rand(1, views, h, w, 1) + 0.5
    gp = torch.cat([0.1 * gd, -0.1 * gd, gd], -1)
    gpose = torch.rand(1, views, 9)
    mask = torch.ones(1, views, h, w, dtype=torch.bool)
    sim = torch.ones(1, dtype=torch.bool)
    ph = {"forward": [], "loss": [], "backward": [], "optimizer": []}

    def step():
        t0 = now()
        o = m(x)
        t1 = now()
        loss, reported = hybrid(o, gpose, gd, gp, mask, sim)
        _ = [float(r.detach()) for r in reported]  # the logged values, read as the trainer logs them
        t2 = now()
        loss.backward()
        t3 = now()
        opt.step()
        opt.zero_grad(set_to_none=True)
        t4 = now()
        return t4 - t0, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)

    step()
    t = []
    for _ in range(reps):
        total, parts_s = step()
        t.append(total)
        for k, v in zip(ph, parts_s):
            ph[k].append(v)
    ms = 1e3 * sorted(t)[len(t) // 2]
    med = {k: 1e3 * sorted(v)[len(v) // 2] for k, v in ph.items()}
    print(json.dumps(dict(config=name, views=views, h=h, w=w, threads=torch.get_num_threads(), step_ms=ms,
                          samples_per_s=1e3 / ms, peak_mib=peak_mib(), parts_ms=med)), flush=True)


def parts(name, views, h, w, reps):
    """Forward ms of each part, the same split as `train bench --what vggt-parts`."""
    torch.manual_seed(0)
    m = VGGT(presets(name)).eval()
    x = torch.rand(1, views, 3, h, w)

    def tm(f):
        f()
        t = []
        for _ in range(reps):
            t0 = now(); f(); t.append(now() - t0)
        return 1e3 * sorted(t)[len(t) // 2]

    with torch.no_grad():
        toks, ps = m.aggregator(x)
        flat = ((x - m.aggregator.mean) / m.aggregator.std).reshape(views, 3, h, w)
        dino = tm(lambda: m.aggregator.patch_embed(flat))
        allp = tm(lambda: m.aggregator(x))
        rows = {"DINO patch embed": dino, "frame/global blocks": allp - dino,
                "camera head": tm(lambda: m.camera_head(toks[-1])),
                "depth head": tm(lambda: m.depth_head(toks, h, w, ps)),
                "point head": tm(lambda: m.point_head(toks, h, w, ps))}
    print(json.dumps(dict(config=name, views=views, h=h, w=w, threads=torch.get_num_threads(), parts_ms=rows)), flush=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--check")
    ap.add_argument("--bench")
    ap.add_argument("--parts")
    ap.add_argument("--train-step")
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--h", type=int, default=294)
    ap.add_argument("--w", type=int, default=518)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default=DEVICE, help="cpu (default), cuda, cuda:N")
    ap.add_argument("--no-backward", action="store_true")
    a = ap.parse_args()
    use_device(a.device)
    torch.set_num_threads(a.threads)
    if a.check:
        check(a.check)
    if a.bench:
        bench(a.bench, a.views, a.h, a.w, a.reps, not a.no_backward)
    if a.parts:
        parts(a.parts, a.views, a.h, a.w, a.reps)
    if a.train_step:
        train_step(a.train_step, a.views, a.h, a.w, a.reps)

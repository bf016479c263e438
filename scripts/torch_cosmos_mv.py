"""PyTorch twin of our burn multi-view Cosmos DiT, for side-by-side benchmarks
(`train bench --what dit --torch PYTHON`).

Written by us from ../shared/specs/videogen.md §4.1 (the forward spec our Rust code follows); it
is not the upstream code. It loads upstream-named (diffusers) weights, so `--check FIXTURE_DIR`
compares it with a `cosmos_mv_*` parity fixture before any timing is trusted.

    python scripts/torch_cosmos_mv.py --check $R2E_FIXTURES/cosmos_mv_tiny
    python scripts/torch_cosmos_mv.py --bench '{"in":19,"out":3,"hidden":64,"heads":2,"layers":4,
        "text":64,"lora":16,"patch":[1,4,4],"rows":12,"views":3,"t":6,"h":24,"w":32,"n_mem":2,"text_len":8}'
"""
import argparse, json, math, os, sys, time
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



def rms(x, w, eps):
    return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + eps) * w


def ln(x):
    return F.layer_norm(x, x.shape[-1:], eps=1e-6)


class Ada(nn.Module):
    def __init__(s, d, lora, k):
        super().__init__()
        s.linear_1 = nn.Linear(d, lora, bias=False)
        s.linear_2 = nn.Linear(lora, k * d, bias=False)
        s.k = k

    def forward(s, et, temb):
        m = s.linear_2(s.linear_1(F.silu(et))) + temb[..., : s.k * et.shape[-1]]
        return m.chunk(s.k, -1)


class Attn(nn.Module):
    def __init__(s, d, kv, hd):
        super().__init__()
        s.to_q, s.to_k, s.to_v = nn.Linear(d, d, bias=False), nn.Linear(kv, d, bias=False), nn.Linear(kv, d, bias=False)
        s.to_out = nn.ModuleList([nn.Linear(d, d, bias=False)])
        s.norm_q, s.norm_k = nn.Module(), nn.Module()
        s.norm_q.weight, s.norm_k.weight = nn.Parameter(torch.ones(hd)), nn.Parameter(torch.ones(hd))


def heads(x, lin, w, h):
    n, l, _ = x.shape
    y = lin(x).view(n, l, h, -1)
    return rms(y, w, 1e-5).transpose(1, 2)


def rot_half(x):
    a, b = x.chunk(2, -1)
    return torch.cat([-b, a], -1)


class Block(nn.Module):
    def __init__(s, d, h, text, lora):
        super().__init__()
        hd = d // h
        s.norm1, s.norm2, s.norm3 = Ada(d, lora, 3), Ada(d, lora, 3), Ada(d, lora, 3)
        s.attn1, s.attn2 = Attn(d, d, hd), Attn(d, text, hd)
        s.ff = nn.Module()
        s.ff.net = nn.ModuleList([nn.Module(), nn.Identity(), nn.Linear(4 * d, d, bias=False)])
        s.ff.net[0].proj = nn.Linear(d, 4 * d, bias=False)
        s.h = h

    def forward(s, x, et, temb, cos, sin, text, views, cross):
        bv, l, d = x.shape
        b, h = bv // views, s.h
        sh, sc, g = s.norm1(et, temb)
        y = ln(x) * (1 + sc) + sh
        a = s.attn1
        q = heads(y, a.to_q, a.norm_q.weight, h)
        k = heads(y, a.to_k, a.norm_k.weight, h)
        v = a.to_v(y).view(bv, l, h, -1).transpose(1, 2)
        q, k = q * cos + rot_half(q) * sin, k * cos + rot_half(k) * sin
        if cross:
            grp = lambda t: t.reshape(b, views, h, l, -1).transpose(1, 2).reshape(b, h, views * l, -1)
            o = F.scaled_dot_product_attention(grp(q), grp(k), grp(v))
            o = o.reshape(b, h, views, l, -1).transpose(1, 2).reshape(bv, h, l, -1)
        else:
            o = F.scaled_dot_product_attention(q, k, v)
        x = x + g * a.to_out[0](o.transpose(1, 2).reshape(bv, l, d))
        sh, sc, g = s.norm2(et, temb)
        y = (ln(x) * (1 + sc) + sh).reshape(b, views * l, d)
        a = s.attn2
        q = heads(y, a.to_q, a.norm_q.weight, h)
        k = heads(text, a.to_k, a.norm_k.weight, h)
        v = a.to_v(text).view(b, text.shape[1], h, -1).transpose(1, 2)
        o = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(bv, l, d)
        x = x + g * a.to_out[0](o)
        sh, sc, g = s.norm3(et, temb)
        y = ln(x) * (1 + sc) + sh
        return x + g * s.ff.net[2](F.gelu(s.ff.net[0].proj(y)))


def rope(hd, t, hh, ww, fps, scale):
    dh = hd // 6 * 2
    dims = [hd - 2 * dh, dh, dh]
    fr = []
    for dim, r in zip(dims, scale):
        theta = 10000.0 * r ** (dim / (dim - 2))
        fr.append(theta ** (-torch.arange(0, dim, 2, dtype=torch.float64) / dim))
    ti, hi, wi = torch.meshgrid(torch.arange(t, dtype=torch.float64) * 24.0 / fps, torch.arange(hh, dtype=torch.float64), torch.arange(ww, dtype=torch.float64), indexing="ij")
    ang = torch.cat([ti.reshape(-1, 1) * fr[0], hi.reshape(-1, 1) * fr[1], wi.reshape(-1, 1) * fr[2]], -1)
    ang = torch.cat([ang, ang], -1)
    return ang.cos().float(), ang.sin().float()


class Dit(nn.Module):
    def __init__(s, c):
        super().__init__()
        d, s.c = c["hidden"], c
        pt, ph, pw = c["patch"]
        s.patch_embed = nn.Module()
        s.patch_embed.proj = nn.Linear((c["in"] + 1) * pt * ph * pw, d, bias=False)
        s.time_embed = nn.Module()
        s.time_embed.t_embedder = nn.Module()
        s.time_embed.t_embedder.linear_1 = nn.Linear(d, d, bias=False)
        s.time_embed.t_embedder.linear_2 = nn.Linear(d, 3 * d, bias=False)
        s.time_embed.norm = nn.Module()
        s.time_embed.norm.weight = nn.Parameter(torch.ones(d))
        s.view_embed = nn.Parameter(torch.randn(c["views"], d))
        s.view_ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 3 * d))
        s.transformer_blocks = nn.ModuleList([Block(d, c["heads"], c["text"], c["lora"]) for _ in range(c["layers"])])
        s.norm_out = Ada(d, c["lora"], 2)
        s.proj_out = nn.Linear(d, c["out"] * pt * ph * pw, bias=False)

    def forward(s, x, mask, t, text, pad, views, fps=30.0):
        c, d = s.c, s.c["hidden"]
        bv, _, nt, hh, ww = x.shape
        pt, ph, pw = c["patch"]
        p = F.interpolate(pad, size=(hh, ww), mode="nearest").view(1, 1, 1, hh, ww).expand(bv, 1, nt, hh, ww)
        x = torch.cat([x, mask, p], 1)
        ch = x.shape[1]
        x = x.reshape(bv, ch, nt // pt, pt, hh // ph, ph, ww // pw, pw).permute(0, 2, 4, 6, 1, 3, 5, 7)
        tg, hg, wg = nt // pt, hh // ph, ww // pw
        tok = s.patch_embed.proj(x.reshape(bv, tg, hg, wg, -1)).reshape(bv, -1, d)
        l = tok.shape[1]
        cos, sin = rope(d // c["heads"], tg, hg, wg, fps, [1.0, 3.0, 3.0])
        half = d // 2
        f = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
        arg = t.reshape(-1, 1) * f
        sin_e = torch.cat([arg.cos(), arg.sin()], 1)
        te = s.time_embed
        temb = te.t_embedder.linear_2(F.silu(te.t_embedder.linear_1(sin_e))).view(bv, nt, 3 * d)
        et = rms(sin_e, te.norm.weight, 1e-6).view(bv, nt, d)
        vidx = torch.arange(bv) % s.view_embed.shape[0]
        temb = temb + s.view_ada(s.view_embed[vidx]).view(bv, 1, 3 * d)
        per = lambda e: e.view(bv, nt, 1, -1).expand(bv, nt, hg * wg, e.shape[-1]).reshape(bv, l, -1)
        temb, et = per(temb), per(et)
        h = tok
        for i, blk in enumerate(s.transformer_blocks):
            h = blk(h, et, temb, cos, sin, text, views, i % 3 == 0)
        sh, sc = s.norm_out(et, temb)
        y = s.proj_out(ln(h) * (1 + sc) + sh)
        y = y.reshape(bv, tg, hg, wg, ph, pw, pt, c["out"]).permute(0, 7, 1, 6, 2, 4, 3, 5)
        return y.reshape(bv, c["out"], nt, hh, ww)


def load_st(path):
    from safetensors.torch import load_file
    return load_file(path, device=DEVICE)


def check(fx):
    cfg = json.load(open(os.path.join(fx, "config.json")))
    c = dict(**{"in": cfg["in_channels"], "out": cfg["out_channels"], "hidden": cfg["num_attention_heads"] * cfg["attention_head_dim"], "heads": cfg["num_attention_heads"], "layers": cfg["num_layers"], "text": cfg["text_embed_dim"], "lora": cfg["adaln_lora_dim"], "patch": cfg["patch_size"], "views": cfg["_call"]["n_view"]})
    m = Dit(c)
    m.load_state_dict(load_st(os.path.join(fx, "weights.safetensors")), strict=True)
    i, o = load_st(os.path.join(fx, "inputs.safetensors")), load_st(os.path.join(fx, "outputs.safetensors"))
    bv, t = i["timestep"].shape[0], i["timestep"].shape[2]
    with torch.no_grad():
        y = m(i["hidden_states"], i["condition_mask"], i["timestep"].reshape(bv, t), i["encoder_hidden_states"], i["padding_mask"], c["views"])
    err = ((y - o["sample"]).abs().max() / o["sample"].abs().max()).item()
    print(json.dumps({"check": fx, "rel_max_err": err}))
    sys.exit(0 if err < 1e-5 else 1)


def bench(c, threads, reps):
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    m = Dit(c)
    rows, v = c["rows"], c["views"]
    x = torch.randn(rows, c["in"] - 1, c["t"], c["h"], c["w"])
    mask = torch.zeros(rows, 1, c["t"], c["h"], c["w"])
    mask[:, :, : c["n_mem"]] = 1
    t = torch.rand(rows, c["t"])
    text = torch.randn(rows // v, c["text_len"], c["text"])
    pad = torch.zeros(1, 1, c["h"], c["w"])
    tgt = torch.randn(rows, c["out"], c["t"], c["h"], c["w"])
    opt = torch.optim.AdamW(m.parameters(), lr=1e-4, betas=(0.9, 0.95), weight_decay=5e-5)

    def fwd():
        with torch.no_grad():
            m(x, mask, t, text, pad, v)

    def step():
        loss = ((m(x, mask, t, text, pad, v) - tgt) ** 2 * (1 - mask)).mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(m.parameters(), 1.0)
        opt.step()

    out = {}
    for name, f in [("forward_ms", fwd), ("train_step_ms", step)]:
        f()
        ts = []
        for _ in range(reps):
            t0 = now()
            f()
            ts.append((now() - t0) * 1e3)
        out[name] = sorted(ts)[len(ts) // 2]
    out["torch"] = torch.__version__
    print(json.dumps(out))


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--check")
    ap.add_argument("--bench")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default=DEVICE, help="cpu (default), cuda, cuda:N")
    ap.add_argument("--reps", type=int, default=5)
    a = ap.parse_args()
    use_device(a.device)
    if a.check:
        check(a.check)
    if a.bench:
        bench(json.loads(a.bench), a.threads, a.reps)

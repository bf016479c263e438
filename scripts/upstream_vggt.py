"""Time the upstream facebookresearch/vggt model code — a local checkout, never part of this
repository — on the configurations `scripts/torch_vggt.py` (our twin) times, for `train bench
--what vggt --upstream-vggt DIR`: the same random-weight network sizes, input, loss
(`depth.mean() + pose_enc[-1].mean()`) and reps, so the bench can count each ratio against the
faster of the two PyTorch implementations.

    python scripts/upstream_vggt.py --repo ~/src/vggt --bench mid --threads 2
    # one JSON line: {"fwd_ms": ..., "fwd_bwd_ms": ...}

Only the aggregator, the camera head and the two DPT heads are built (no track head, no hub
download: the DINO patch embed is constructed with random weights, as ours is).
"""
import argparse, json, sys, time

import torch

SIZES = {
    # embed_dim, depth, heads, DINO variant, camera-head heads, DPT features, out_channels, layer idx
    "tiny": (64, 2, 4, None, 4, 16, [8, 16, 32, 32], [0, 0, 1, 1]),
    "mid": (384, 12, 6, "dinov2_vits14_reg", 6, 64, [48, 96, 192, 384], [2, 5, 8, 11]),
    # VGGT-1B as released (track head left out, as in ours)
    "1b": (1024, 24, 16, "dinov2_vitl14_reg", 16, 256, [256, 512, 1024, 1024], [4, 11, 17, 23]),
}


def build(name):
    from vggt.models.aggregator import Aggregator
    from vggt.heads.camera_head import CameraHead
    from vggt.heads.dpt_head import DPTHead

    dim, depth, heads, dino, cam_heads, feats, oc, idx = SIZES[name]
    if dino is None:
        raise SystemExit(f"{name}: upstream's DINO variants start at ViT-S (384-d); only `mid` is comparable")
    agg = Aggregator(img_size=518, patch_size=14, embed_dim=dim, depth=depth, num_heads=heads, patch_embed=dino)
    cam = CameraHead(dim_in=2 * dim, trunk_depth=4, num_heads=cam_heads)
    dpt = lambda out, act: DPTHead(dim_in=2 * dim, output_dim=out, activation=act, conf_activation="expp1",
                                   features=feats, out_channels=oc, intermediate_layer_idx=idx)
    return torch.nn.ModuleDict(dict(agg=agg, cam=cam, depth=dpt(2, "exp"), point=dpt(4, "inv_log")))


def forward(m, x):
    tokens, start = m["agg"](x)
    pose = m["cam"](tokens)
    depth, _ = m["depth"](tokens, images=x, patch_start_idx=start)
    m["point"](tokens, images=x, patch_start_idx=start)
    return depth, pose


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repo", required=True, help="a checkout of facebookresearch/vggt")
    ap.add_argument("--bench", default="mid")
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--h", type=int, default=294)
    ap.add_argument("--w", type=int, default=518)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--dtype", default="f32", choices=["f32", "bf16", "autocast-bf16"],
                    help="bf16: weights and input in bf16 (as our bf16 default dtype), under autocast so that "
                    "upstream's f32 positional embeddings in the DPT heads meet bf16 convolutions; "
                    "autocast-bf16: f32 weights under torch.autocast('cpu', bfloat16), as upstream's demo runs on GPU")
    ap.add_argument("--fwd-only", action="store_true", help="time the forward only (fwd_bwd_ms is null)")
    a = ap.parse_args()
    sys.path.insert(0, a.repo)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    m = build(a.bench)
    x = torch.rand(1, a.views, 3, a.h, a.w)
    if a.dtype == "bf16":
        m, x = m.to(torch.bfloat16), x.to(torch.bfloat16)
    cast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=a.dtype != "f32")
    with torch.no_grad(), cast:
        m.eval()
        forward(m, x)
        t = []
        for _ in range(a.reps):
            t0 = time.perf_counter(); forward(m, x); t.append(time.perf_counter() - t0)
        fwd = 1e3 * sorted(t)[len(t) // 2]
    if a.fwd_only:
        print(json.dumps(dict(config=a.bench, dtype=a.dtype, torch=torch.__version__, fwd_ms=fwd, fwd_bwd_ms=None)), flush=True)
        return
    m.train()
    t = []
    for _ in range(max(1, a.reps - 1) + 1):
        t0 = time.perf_counter()
        depth, pose = forward(m, x)
        (depth.mean() + pose[-1].mean()).backward()
        t.append(time.perf_counter() - t0)
        m.zero_grad(set_to_none=True)
    bwd = 1e3 * sorted(t[1:])[len(t[1:]) // 2]
    print(json.dumps(dict(config=a.bench, torch=torch.__version__, fwd_ms=fwd, fwd_bwd_ms=bwd)), flush=True)


if __name__ == "__main__":
    main()

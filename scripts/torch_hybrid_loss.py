"""The authors' released Metric-VGGT objective (`loss.kind = "hybrid"`) in PyTorch, for the
PyTorch side of `train bench --what recon-step`, so that both sides of that row run the same
loss. Written by us from the formulas our Rust loss follows (train/src/recon/loss, described in
../shared/specs/); it is not the authors' code.

    L = 10·camera + conf_point + conf_depth + (grad_depth + grad_point)

camera: over frames with weights [0.2, 1, 1] (3 frames; otherwise 0.6^(S−1−i)), on sim samples,
T + R + 0.5·FL of the mean |pred − gt| (NaN/Inf → 0, clamped at 100); depth and point terms: the
mean of frame 0's masked `reg·conf − 0.2·log conf` plus the other frames' mean, and the 4-scale
gradient loss (finite differences of the masked error, clamped at 100) split the same way; the
plain `reg` means are computed and reported, as released, but not optimised.
"""
import torch


def fix(x):
    """check_and_fix_inf_nan(x, hard_max=100)."""
    return torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0).clamp(-100.0, 100.0)


def camera(pred, gt, sim):
    """pred, gt [B, S, 9]; sim [B] bool."""
    s = pred.shape[1]
    if not bool(sim.any()):
        return (pred * 0).mean()
    fw = [0.2, 1.0, 1.0] if s == 3 else [0.6 ** (s - 1 - i) for i in range(s)]
    d = fix((pred[sim] - gt[sim]).abs()).clamp(max=100.0)
    t = sum(fw[i] * d[:, i, 0:3].mean() for i in range(s)) / s
    r = sum(fw[i] * d[:, i, 3:7].mean() for i in range(s)) / s
    fl = sum(fw[i] * d[:, i, 7:9].mean() for i in range(s)) / s
    return t + r + 0.5 * fl


def gradient(pred, gt, mask):
    """pred, gt [N, H, W, C]; mask [N, H, W]: the finite-difference term at one scale."""
    m = mask.unsqueeze(-1).expand_as(pred)
    n = int(m.sum())
    if n == 0:
        return (pred * 0).sum()
    diff = (pred - gt) * m
    mf = m.float()
    gx = ((diff[:, :, 1:] - diff[:, :, :-1]).abs() * (mf[:, :, 1:] * mf[:, :, :-1])).clamp(max=100.0)
    gy = ((diff[:, 1:] - diff[:, :-1]).abs() * (mf[:, 1:] * mf[:, :-1])).clamp(max=100.0)
    return (gx.sum() + gy.sum()) / n


def multi_scale(pred, gt, mask, scales=4):
    return sum(gradient(pred[:, ::2**i, ::2**i], gt[:, ::2**i, ::2**i], mask[:, ::2**i, ::2**i])
               for i in range(scales)) / scales


def term(pred, gt, mask, conf, alpha=0.2):
    """pred, gt [B, S, H, W, C]; mask, conf [B, S, H, W] → (conf, reg, grad)."""
    b, s, h, w, c = pred.shape
    d = gt - pred
    reg = fix(d.abs().squeeze(-1) if c == 1 else d.pow(2).sum(-1).clamp(min=1e-24).sqrt())
    conf_l = fix(reg * conf - alpha * conf.log())
    out = [0.0, 0.0, 0.0]
    for a, n in ((0, 1), (1, s - 1)):
        if n == 0:
            continue
        m = mask[:, a:a + n]
        k = m.sum()
        if int(k) == 0:
            continue
        out[0] = out[0] + conf_l[:, a:a + n][m].sum() / k
        out[1] = out[1] + reg[:, a:a + n][m].sum() / k
        out[2] = out[2] + multi_scale(pred[:, a:a + n].reshape(b * n, h, w, c),
                                      gt[:, a:a + n].reshape(b * n, h, w, c), m.reshape(b * n, h, w))
    return out


def hybrid(o, gt_pose, gt_depth, gt_points, mask, sim):
    """o: the model's outputs (pose_enc_list, depth, depth_conf, world_points,
    world_points_conf); mask [B, S, H, W] bool; sim [B] bool. Returns (objective, reg terms)."""
    cam = camera(o["pose_enc_list"][-1], gt_pose, sim)
    dc, dr, dg = term(o["depth"], gt_depth, mask, o["depth_conf"])
    pmask = mask & sim.view(-1, 1, 1, 1)
    pc, pr, pg = term(o["world_points"], gt_points, pmask, o["world_points_conf"])
    return 10.0 * cam + pc + dc + (dg + pg), (dr, pr)

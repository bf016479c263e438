"""PyTorch's f32 (or, with `--dtype bf16`, bf16) matmul GFLOP/s on the shapes `train bench --what gemm` passes (`MxKxN`), for the
table beside the backend's: `python scripts/torch_gemm.py --threads 2 2346x384x1536 ...` prints
one JSON line `{"torch": version, "gflops": [...]}` (the best of 7 after a warm-up, as the
bench's own column)."""

import argparse
import json
import time

import torch


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--dtype", default="f32", choices=["f32", "bf16"])
    p.add_argument("shapes", nargs="+")
    a = p.parse_args()
    dt = torch.bfloat16 if a.dtype == "bf16" else torch.float32
    torch.set_num_threads(a.threads)
    out = []
    for s in a.shapes:
        m, k, n = (int(x) for x in s.split("x"))
        x, y = torch.randn(m, k, dtype=dt), torch.randn(k, n, dtype=dt)
        x @ y
        ts = []
        for _ in range(7):
            t = time.perf_counter()
            x @ y
            ts.append(time.perf_counter() - t)
        out.append(2 * m * k * n / min(ts) / 1e9)
    print(json.dumps({"torch": torch.__version__, "gflops": out}))


if __name__ == "__main__":
    main()

"""PyTorch's CPU convolutions on the face ResNet-18's layer shapes (batch 16):
forward, input gradient and weight gradient, best of 5, one JSON line per layer.
Run by `cargo bench --bench conv` as the reference beside facereel's training
convolution. Arguments: threads, then the layers as cin,h,w,cout,k,stride;..."""
import json
import sys
import time

import torch

torch.set_num_threads(int(sys.argv[1]))
N = 16


def best(f):
    f()
    t_best = float("inf")
    for _ in range(5):
        t = time.perf_counter()
        f()
        t_best = min(t_best, time.perf_counter() - t)
    return t_best


for layer in sys.argv[2].split(";"):
    cin, h, w, cout, k, s = (int(v) for v in layer.split(","))
    p = k // 2
    x = torch.randn(N, cin, h, w)
    wt = torch.randn(cout, cin, k, k)
    dy = torch.randn_like(torch.nn.functional.conv2d(x, wt, stride=s, padding=p))
    fwd = best(lambda: torch.nn.functional.conv2d(x, wt, stride=s, padding=p))
    dx = best(lambda: torch.nn.grad.conv2d_input(x.shape, wt, dy, stride=s, padding=p))
    dw = best(lambda: torch.nn.grad.conv2d_weight(x, wt.shape, dy, stride=s, padding=p))
    print(json.dumps({"layer": layer, "fwd": fwd, "dx": dx, "dw": dw}))

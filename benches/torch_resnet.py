"""The classifier network of crates/train/src/net.rs in PyTorch, timed on the CPU.

Run by `cargo bench --bench train` so that burn's training rate is printed
beside PyTorch's, measured in the same run on the same machine. The network
matches train::net: ResNet-18 BasicBlocks (64-128-256-512), batch norm, Leaky
ReLU 0.01, a two-layer head ending in a sigmoid, Glorot-uniform weights, and
Adam with the paper's settings (beta1 0.5, beta2 0.999, eps 1e-10, weight
decay 1e-7). Prints one JSON line per model kind: the best of ROUNDS timed
rounds (3 unless given).

With `eval`, times inference instead (eval mode, no autograd) on the batches
the ort side of the benchmark feeds: 64 frames, so 128 eye crops or 64 faces.

usage: python torch_resnet.py STEPS THREADS [ROUNDS]
       python torch_resnet.py eval THREADS [ROUNDS]
"""

import json
import sys
import time

import torch
from torch import nn

SLOPE = 0.01
# Best of this many timed rounds unless told (the third argument): the
# machines are noisy. The burn benchmark asks for one round at a time and
# alternates with its own rounds, so both sides see the same machine.
ROUNDS = 3


def conv(cin, cout, k, stride):
    c = nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=False)
    nn.init.xavier_uniform_(c.weight)
    return c


class Block(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = conv(cin, cout, 3, stride)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = conv(cout, cout, 3, 1)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down = None
        if cin != cout or stride != 1:
            self.down = nn.Sequential(conv(cin, cout, 1, stride), nn.BatchNorm2d(cout))
        self.act = nn.LeakyReLU(SLOPE)

    def forward(self, x):
        identity = x if self.down is None else self.down(x)
        out = self.act(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.act(out + identity)


class ResNet18(nn.Module):
    def __init__(self, channels, outputs, width=64):
        super().__init__()
        stages = [width, 2 * width, 4 * width, 8 * width]
        self.conv1 = conv(channels, width, 7, 2)
        self.bn1 = nn.BatchNorm2d(width)
        self.pool = nn.MaxPool2d(3, 2, 1)
        blocks, cin = [], width
        for i, c in enumerate(stages):
            stride = 1 if i == 0 else 2
            blocks += [Block(cin, c, stride), Block(c, c, 1)]
            cin = c
        self.blocks = nn.Sequential(*blocks)
        hidden = max(8 * width // 4, 8)
        self.fc1 = nn.Linear(8 * width, hidden)
        self.fc2 = nn.Linear(hidden, outputs)
        for fc in (self.fc1, self.fc2):
            nn.init.xavier_uniform_(fc.weight)
        self.act = nn.LeakyReLU(SLOPE)

    def forward(self, x):
        x = self.pool(self.act(self.bn1(self.conv1(x))))
        x = self.blocks(x)
        x = torch.flatten(nn.functional.adaptive_avg_pool2d(x, 1), 1)
        return torch.sigmoid(self.fc2(self.act(self.fc1(x))))


def rate(channels, h, w, outputs, steps, rounds, batch=16):
    torch.manual_seed(0)
    net = ResNet18(channels, outputs).train()
    opt = torch.optim.Adam(
        net.parameters(), lr=5e-5, betas=(0.5, 0.999), eps=1e-10, weight_decay=1e-7
    )
    x = torch.rand(batch, channels, h, w)
    y = torch.rand(batch, outputs)

    def step():
        opt.zero_grad()
        loss = nn.functional.mse_loss(net(x), y)
        loss.backward()
        opt.step()

    step()  # warm-up, as the burn side does
    best = 0.0
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(steps):
            step()
        best = max(best, steps * batch / (time.perf_counter() - t))
    return best


def eval_rate(channels, h, w, outputs, crops, rounds, seconds=2.0):
    torch.manual_seed(0)
    net = ResNet18(channels, outputs).eval()
    x = torch.rand(crops, channels, h, w)
    best = 0.0
    with torch.inference_mode():
        net(x)  # warm-up
        for _ in range(rounds):
            n, t = 0, time.perf_counter()
            while time.perf_counter() - t < seconds:
                net(x)
                n += crops
            best = max(best, n / (time.perf_counter() - t))
    return best


def main_eval():
    threads = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    rounds = int(sys.argv[3]) if len(sys.argv) > 3 else ROUNDS
    torch.set_num_threads(threads)
    for kind, shape, outputs, crops in (
        ("blink", (1, 16, 40), 1, 128),
        ("special", (3, 128, 128), 2, 64),
    ):
        r = eval_rate(*shape, outputs, crops, rounds)
        print(json.dumps({"kind": kind, "eval_crops_per_s": r, "torch": torch.__version__}))
        sys.stdout.flush()


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "eval":
        return main_eval()
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    threads = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    rounds = int(sys.argv[3]) if len(sys.argv) > 3 else ROUNDS
    torch.set_num_threads(threads)
    for kind, shape, outputs, n in (
        ("blink", (1, 16, 40), 1, steps),
        ("special", (3, 128, 128), 2, max(1, steps // 2)),
    ):
        r = rate(*shape, outputs, n, rounds)
        print(json.dumps({"kind": kind, "crops_per_s": r, "torch": torch.__version__}))
        sys.stdout.flush()


if __name__ == "__main__":
    main()

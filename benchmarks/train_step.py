"""Training-step throughput (windows/s) of HST-Net presets on CPU, and on a GPU when present.

    python benchmarks/train_step.py [--presets tiny,small,paper] [--batch 8] [--steps 5]

Synthetic inputs of the real shapes (T = 30 frames, 778 vertices); forward + backward +
Adam step. The baseline printed beside each figure is the tiny preset on the same device.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hstnet.model import HSTNet, preset  # noqa: E402


def measure(name: str, device: torch.device, batch: int, steps: int, amp: bool) -> float:
    from hoidata.synth.hand_model import build_hand_arrays

    template = torch.tensor(build_hand_arrays()["v_template"], dtype=torch.float32)
    torch.manual_seed(0)
    net = HSTNet(preset(name), template).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=3e-4)
    x = (template[None, None] + 0.005 * torch.randn(batch, 30, 778, 3)).to(device)
    f = (0.02 * torch.randn(batch, 30, 778, 3)).to(device)
    c = torch.zeros(batch, 3, device=device)
    dtype = torch.bfloat16 if device.type == "cpu" else torch.float16
    for i in range(steps + 1):
        if i == 1:
            if device.type == "cuda":
                torch.cuda.synchronize()
            t0 = time.perf_counter()
        with torch.autocast(device.type, enabled=amp, dtype=dtype):
            loss = ((net(x, f, c).float() - x) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return batch * steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="tiny,small,paper")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--amp", action="store_true")
    args = ap.parse_args()
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    for dev in devices:
        name = torch.cuda.get_device_name() if dev.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"
        batch = args.batch if dev.type == "cpu" else 32
        print(f"{name}, batch {batch}, amp {args.amp}")
        base = None
        for p in args.presets.split(","):
            r = measure(p, dev, batch, args.steps, args.amp)
            base = base or r
            print(f"  {p:<6} {r:>9.1f} windows/s per training step  ({r / base:5.2f}x tiny)")


if __name__ == "__main__":
    main()

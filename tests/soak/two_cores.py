"""Not a test: are the two vCPUs separate cores? One 512² matmul loop alone vs two at once (8 s each).

    .venv/bin/python tests/soak/two_cores.py
"""
import json
import subprocess
import sys

CHILD = r'''
import time, torch, json
torch.set_num_threads(1)
a = torch.randn(512, 512); b = torch.randn(512, 512); o = torch.empty(512, 512)
t0 = time.perf_counter(); n = 0
while time.perf_counter() - t0 < 8.0:
    torch.mm(a, b, out=o); n += 1
print(json.dumps(2 * 512**3 * n / (time.perf_counter() - t0) / 1e9))
'''
def run(k):
    ps = [subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True) for _ in range(k)]
    return [json.loads(p.communicate()[0]) for p in ps]
one = run(1); two = run(2); one_b = run(1)
print(f"1 process: {one[0]:.1f} / {one_b[0]:.1f} GFLOP/s;  2 at once: {two[0]:.1f} + {two[1]:.1f} = {sum(two):.1f} GFLOP/s  "
      f"(2 ÷ 1 = {sum(two) / max(one[0], one_b[0]):.2f})")

"""Prints the README's derived numbers from the two JSON files of this folder."""
import json
import os

D = os.path.dirname(os.path.abspath(__file__))
rows = lambda f: {r["piece"]: r["ms_per_step"] for r in json.load(open(os.path.join(D, f)))["rows"]}
m4, m1 = rows("vq_conv_speed_m4.json"), rows("vq_conv_speed_m1.json")
one = m1["agent_bf16conv"] + m1["vq_subpixel_bf16conv"]
seq = 4 * one
vm = m4["agent_bf16conv_matmul"] + m4["vq_subpixel_bf16conv_matmul"]
vx = m4["agent_bf16conv"] + m4["vq_subpixel_bf16conv"]
print(f"one member: {one:.3f} ms per env step; 4 one after another {seq:.3f} ({seq / one:.2f}x)")
print(f"4 vmapped nn.Conv {vx:.3f} ({vx / one:.1f}x); 4 vmapped matmul {vm:.3f} ({vm / one:.2f}x, "
      f"{seq / vm:.2f}x better than one after another, {1000 / vm:.0f} env steps/s per member)")
print(f"one member, matmul against nn.Conv: agent {m1['agent_bf16conv_matmul'] / m1['agent_bf16conv']:.2f}x, "
      f"VQ-VAE {m1['vq_subpixel_bf16conv_matmul'] / m1['vq_subpixel_bf16conv']:.2f}x; "
      f"shift 4: {m1['agent_bf16conv_shift4'] / m1['agent_bf16conv']:.3f}x")

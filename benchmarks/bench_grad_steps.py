"""dJ/dstp of jaxplan.diff.mapping_objective against central differences of the same function (its
discrete choices held) at h = 1e-3 .. 1e-4 x Eq. 5's stp, on the origami and the cosine surface (the
setup of tests/test_diff.py). Lengths in mm.

    python benchmarks/bench_grad_steps.py
"""
import jax
import jax.numpy as jnp

from jaxplan import diff, patterns, planner, surfaces

CASES = {"origami": (surfaces.origami, patterns.zigzag(1.5, 6.0, 6.0, center=(6.0, 6.0))),
         "cosine": (surfaces.cosine_surface, patterns.zigzag(1.5, 6.0, 6.0))}
FACTORS = (0.62, 0.8, 0.93, 1.17, 1.37)
for name, (make, uvp) in CASES.items():
    c = make(); a = planner.auto_stp(planner.SurfaceQuery.of(c).density)
    surf = diff.prepare(c, 2.0 * a); slots = diff.slots_for(uvp, 0.5 * a)
    f = lambda surf, uv, s, held: diff.mapping_objective(surf, uv, s, max_steps=slots, frozen=held, aux=True)
    jitted = jax.jit(jax.value_and_grad(f, argnums=(1, 2), has_aux=True))
    vg = lambda uv, s, held: jitted(surf, uv, s, diff.no_choices(surf, uv, slots) if held is None else held)
    uv = jnp.asarray(uvp, jnp.float32)
    for k in FACTORS:
        s = k * a
        (j, d), (_, g) = vg(uv, s, None)
        row = []
        for r in (1e-3, 5e-4, 2.5e-4, 1e-4):
            h = r * a
            fd = (float(vg(uv, s + h, d["choices"])[0][0]) - float(vg(uv, s - h, d["choices"])[0][0])) / (2 * h)
            row.append(f"h={r:g}a: {fd:.6g} ({100*(float(g)-fd)/abs(fd):+.1f}%)")
        print(name, f"stp {s:.4f} g {float(g):.6g}", " | ".join(row), flush=True)

"""What one batched environment step compiles to, per env: top-level fusions, scatters and while
loops of its optimized HLO, and its time on this machine.

    python benchmarks/env_step_ops.py --envs Breakout-MinAtar,Seaquest-MinAtar --num-envs 240

On a GPU, a step this small is latency-bound: its time grows with the number of kernels it
launches (about one per fusion, scatter or dot) more than with the work in each, so the counts
are a device-independent hint of why one game's program runs slower than another's.  On the CPU
backend a fusion is a CPU loop nest and threefry a while loop (one custom call on a GPU), so the
counts are a proxy for GPU kernels, good for comparing envs with each other.
"""

from __future__ import annotations

import argparse
import collections
import inspect
import sys
import time
from pathlib import Path

import gymnax
import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
import hlo_kernels  # noqa: E402

from anstep_jax import envs  # noqa: E402

OPS = ("fusion", "scatter", "while", "sort", "dot")


def count_ops(hlo_text: str) -> dict[str, int]:
    """Instructions of each kind in ``OPS`` over all computations of ``hlo_text``
    (``hlo_kernels.INSTR``'s opcode; a result type may be one shape or a tuple)."""
    kinds = collections.Counter(m.group(4) for m in map(hlo_kernels.INSTR.match,
                                                        hlo_text.split("\n")) if m)
    return {k: kinds[k] for k in OPS}


def fusions_by_function(hlo_text: str, env_file: str) -> collections.Counter:
    """Top-level fusions of ``hlo_text`` by the function of ``env_file`` (a basename, such as
    ``seaquest.py``) they were traced in: the outermost frame of that file in each fusion's stack
    (``reset_env``, which gymnax's auto-reset runs every step, ``get_obs``, ...), or, inside
    ``step_env``, the function it called (``step_env`` itself where it is the only frame);
    ``(elsewhere)`` where no frame is in that file (the auto-reset's selects, no metadata)."""
    comps, stack = hlo_kernels.parse(hlo_text)
    fused = {c for instrs in comps.values() for i in instrs if i["op"] == "fusion"
             for c in i["calls"]}
    by = collections.Counter()
    for name, instrs in comps.items():
        if name in fused:
            continue
        for i in instrs:
            if i["op"] != "fusion":
                continue
            own = [fn for f, fn, _ in (stack(i["frame"]) if i["frame"] else []) if f == env_file]
            if not own:
                by["(elsewhere)"] += 1
            else:  # inside step_env: the function it called; else the outermost (reset_env)
                by[own[-2] if own[-1].endswith("step_env") and len(own) > 1 else own[-1]] += 1
    return by


def batched_step(env: envs.Env, num_envs: int):
    """A jitted ``(key, states) -> (states, EnvStep)`` over ``num_envs`` environments, random actions."""
    def step(key, states):
        if env.discrete:
            actions = jax.random.randint(key, (num_envs,), 0, env.num_actions)
        else:
            actions = jax.random.uniform(key, (num_envs, env.num_actions), minval=env.action_low,
                                         maxval=env.action_high)
        return jax.vmap(env.step)(jax.random.split(key, num_envs), states, actions)
    return jax.jit(step)


def measure(env: envs.Env, num_envs: int, repeats: int) -> tuple[str, dict[str, int], float]:
    """``(optimized HLO, count_ops of it, ms per batched step)`` of ``env``'s ``num_envs``-env step."""
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), num_envs))[1]
    step = batched_step(env, num_envs)
    hlo = step.lower(jax.random.PRNGKey(1), states).compile().as_text()
    jax.block_until_ready(step(jax.random.PRNGKey(1), states))
    start = time.perf_counter()
    for i in range(repeats):
        out = step(jax.random.PRNGKey(i), states)
    jax.block_until_ready(out)
    return hlo, count_ops(hlo), (time.perf_counter() - start) / repeats * 1e3


def env_file(name: str) -> str:
    """Basename of the source file of gymnax env ``name``'s class (where its step is written)."""
    return Path(inspect.getfile(type(gymnax.make(name)[0]))).name


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", default="Breakout-MinAtar,Seaquest-MinAtar,Freeway-MinAtar,"
                   "SpaceInvaders-MinAtar,Asterix-MinAtar")
    p.add_argument("--num-envs", type=int, default=240)
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--by-function", type=int, default=0, metavar="K",
                   help="also list each env's K functions that trace the most fusions")
    p.add_argument("--reset-pool", action="store_true",
                   help="also count and time each env with pooled resets (make_env(..., "
                   "reset_pool=True): the step without the fresh reset), on the row below")
    args = p.parse_args(argv)
    names = [n.strip() for n in args.envs.split(",") if n.strip()]
    for name in names:
        envs.check_env_name(name)
        if args.by_function and name in envs.BRAX_ENVS:
            p.error(f"--by-function reads gymnax source files; {name} is a brax env")
    print(f"device {jax.devices()[0].device_kind}, jax {jax.__version__}, {args.num_envs} envs")
    print("| env | " + " | ".join(OPS) + " | ms per batched step |")
    print("|---|" + "---|" * (len(OPS) + 1))
    by_function = {}
    for name in names:
        for pooled in (False, True) if args.reset_pool else (False,):
            label = name + (" (pooled reset)" if pooled else "")
            env = envs.make_env(name, reset_pool=True) if pooled else envs.make_env(name)
            hlo, counts, ms = measure(env, args.num_envs, args.repeats)
            print(f"| {label} | " + " | ".join(str(counts[k]) for k in OPS) + f" | {ms:.2f} |",
                  flush=True)
            if args.by_function:
                by = fusions_by_function(hlo, env_file(name))
                by_function[label] = ", ".join(f"{fn} {n}" for fn, n in by.most_common(args.by_function))
    for name, line in by_function.items():
        print(f"{name} fusions by function: {line}")


if __name__ == "__main__":
    main()

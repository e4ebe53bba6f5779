"""The README's "Use the target kernel in your own agent" snippet runs as written, and its target
is the n-step return of the loop reference (tests/reference.py) on the very windows it sampled.

The snippet is a user's first contact with the kernel: this test fails if it drifts from the API
(a renamed argument, a changed return) or from the semantics it states."""

from __future__ import annotations

import collections
import pathlib
import re

import jax
import jax.numpy as jnp
import numpy as np
import reference

from anstep_jax import buffer, targets

STRIDE = 200  # learner updates between two env steps, so that ages span the decay
README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def _snippet() -> str:
    text = README.read_text()
    section = text.split("## Use the target kernel in your own agent", 1)[1]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, "README: no python block under 'Use the target kernel in your own agent'"
    return match.group(1)


def test_readme_kernel_snippet_runs_and_matches_the_reference():
    obs_dim, num_envs, steps = 3, 4, 80
    rng = np.random.default_rng(0)
    # Episodes that end inside the buffer: a terminal and a truncation in every lane's history.
    terminated = np.zeros((steps, num_envs), bool)
    truncated = np.zeros((steps, num_envs), bool)
    terminated[7, :] = True
    truncated[19, :] = True
    terminated[23, 1] = True
    history = [dict(obs=jnp.asarray(rng.normal(size=(num_envs, obs_dim)), jnp.float32),
                    next_obs=jnp.asarray(rng.normal(size=(num_envs, obs_dim)), jnp.float32),
                    action=jnp.zeros(num_envs, jnp.int32),
                    reward=jnp.asarray(rng.normal(size=num_envs), jnp.float32),
                    terminated=jnp.asarray(terminated[t]), truncated=jnp.asarray(truncated[t]))
               for t in range(steps)]
    weights = jnp.asarray(rng.normal(size=obs_dim), jnp.float32)

    code = _snippet()
    # The snippet adds one batch; run it once per step of the history, then keep its last state.
    add_line = next(line for line in code.splitlines() if "buffer.add(" in line)
    setup, after = code.split(add_line)
    ns = dict(obs_dim=obs_dim, num_envs=num_envs, key=jax.random.PRNGKey(3),
              value_fn=lambda obs: obs @ weights)
    exec(setup, ns)  # noqa: S102 - the repository's own README, not user data
    for t, transition_batch in enumerate(history):
        ns.update(transition_batch=transition_batch, update_count=jnp.int32(STRIDE * t))
        exec(add_line.strip(), ns)  # noqa: S102
    exec(after, ns)  # noqa: S102
    buf, win, g = ns["buf"], ns["win"], ns["g"]

    assert g.shape == (256,) and bool(jnp.all(jnp.isfinite(g)))
    # The whole target again by a plain loop over the raw history (no buffer code): the ring never
    # wraps here (10,000 slots, 80 steps), so a sample's slot is its time step t, its policy age is
    # STRIDE (79 - t) updates (0 to 15,800: past the snippet's d = 10,000, so n runs from 32 down
    # to 1), and its n is adaptive n (Eq. 7) cut at the episode's end and the write head.
    lanes, starts = np.asarray(win.lane), np.asarray(win.slot[:, 0])
    ends = collections.Counter()
    for i in range(g.shape[0]):
        lane, t = int(lanes[i]), int(starts[i])
        assert int(win.policy_age[i]) == STRIDE * (steps - 1 - t)
        n = reference.adaptive_n(STRIDE * (steps - 1 - t), 32, 10_000.0)
        ret, discount, k = 0.0, 1.0, 0
        while True:
            step = history[t + k]
            ret += discount * float(step["reward"][lane])
            discount *= 0.99
            k += 1
            if bool(step["terminated"][lane]):  # no bootstrap
                ends["terminal"] += 1
                break
            if bool(step["truncated"][lane]) or k == n or t + k == steps:
                ends["truncation" if bool(step["truncated"][lane]) else
                     "n" if k == n else "write head"] += 1
                ret += discount * float(step["next_obs"][lane] @ weights)
                break
        assert int(win.n[i]) == k, (i, t, lane)
        np.testing.assert_allclose(float(g[i]), ret, rtol=1e-5, atol=1e-5)
    assert len(set(np.asarray(win.n).tolist())) > 8  # many different n in one batch
    assert min(ends[e] for e in ("terminal", "truncation", "n", "write head")) > 0, ends
    # and the snippet's closing claim: the same as targets.nstep_return on the window's arrays
    bootstrap = buffer.gather_bootstrap(buf, win) @ weights
    np.testing.assert_allclose(
        np.asarray(targets.nstep_return(win.reward, buffer.discounts(win, 0.99), win.n, bootstrap)),
        np.asarray(g), rtol=1e-5, atol=1e-5)

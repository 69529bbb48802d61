"""Pictures of the particle tasks (matplotlib, off-screen) and rollout GIFs.

Colours follow the original scenarios (spec §2.1, §3.1, §4.1): Co-Comm landmarks red/green/blue,
speaker grey, listener = goal colour + 0.45; Rover-Tower landmarks from a 6-colour palette,
towers grey, rover = its goal's colour + 0.25; Co-TC collectors light grey (0.85 x treasure
colour while holding), deposit ``d`` = 0.35 x palette[d], treasures palette[type] (dead
treasures are not drawn). Towers and the speaker have no meaningful position (they are drawn
small and hollow).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# seaborn's default ("deep") palette, first 6 colours
PALETTE = np.array(
    [
        [0.298, 0.447, 0.690],
        [0.867, 0.518, 0.322],
        [0.333, 0.659, 0.408],
        [0.769, 0.306, 0.322],
        [0.506, 0.447, 0.702],
        [0.576, 0.471, 0.376],
    ]
)
EXTENT = 1.3


def _circles(env, state) -> list[tuple[np.ndarray, float, np.ndarray, bool]]:
    """(position, radius, rgb, filled) for every drawn entity of one state."""
    pos = np.asarray(state.pos, np.float64)
    out = []
    if env.name == "co_comm":
        lm = np.array([[0.65, 0.15, 0.15], [0.15, 0.65, 0.15], [0.15, 0.15, 0.65]])
        goal = int(state.goal)
        out.append((pos[0], 0.075, np.full(3, 0.25), False))
        for k in range(3):
            out.append((pos[2 + k], 0.04, lm[k], True))
        out.append((pos[1], 0.075, np.clip(lm[goal] + 0.45, 0, 1), True))
    elif env.name == "rover_tower":
        goals = np.asarray(state.goal_of_speaker)
        perm = np.asarray(state.listener_of_speaker)
        for i in range(4):
            out.append((pos[4 + i], 0.075, np.full(3, 0.25), False))
        for k in range(6):
            out.append((pos[8 + k], 0.04, PALETTE[k], True))
        for i in range(4):
            out.append((pos[perm[i]], 0.075, np.clip(PALETTE[goals[i]] + 0.25, 0, 1), True))
    elif env.name == "co_tc":
        alive = np.asarray(state.treasure_alive)
        ttype = np.asarray(state.treasure_type)
        hold = np.asarray(state.holding)
        for m in range(6):
            if alive[m]:
                out.append((pos[8 + m], 0.025, PALETTE[ttype[m]], True))
        for d in range(2):
            out.append((pos[6 + d], 0.075, 0.35 * PALETTE[d], True))
        for c in range(6):
            col = np.full(3, 0.85) if hold[c] < 0 else 0.85 * PALETTE[hold[c]]
            out.append((pos[c], 0.05, col, True))
    else:
        raise ValueError(f"render: unknown task {env.name!r}")
    return out


def render(env, state, size: int = 400) -> np.ndarray:
    """RGB image of one (unbatched) state.

    Args:
      env: an env from ``envs_jax.make``.
      state: its state (no batch axis).
      size: image width and height in pixels.
    Returns:
      [size, size, 3] uint8.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    if np.ndim(state.t) != 0:
        raise ValueError(f"render: expected an unbatched state, got t of shape {np.shape(state.t)}")
    fig = Figure(figsize=(size / 100, size / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(-EXTENT, EXTENT)
    ax.set_ylim(-EXTENT, EXTENT)
    ax.set_aspect("equal")
    ax.axis("off")
    for p, r, col, filled in _circles(env, state):
        ax.add_patch(
            Circle(tuple(p), r, facecolor=col if filled else "none", edgecolor=col, lw=1.5)
        )
    ax.text(-EXTENT + 0.05, EXTENT - 0.15, f"{env.name}  t={int(state.t)}", fontsize=8)
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return img


def _unstack(states) -> list:
    if isinstance(states, (list, tuple)):
        return list(states)
    n = int(np.shape(states.t)[0])
    return [jax.tree.map(lambda x, i=i: x[i], states) for i in range(n)]


def rollout_gif(env, states, path: str, size: int = 300, fps: int = 8) -> str:
    """Write a GIF of states (a list, or one state with a leading time axis) to ``path``."""
    from PIL import Image

    frames = [Image.fromarray(render(env, s, size=size)) for s in _unstack(states)]
    if not frames:
        raise ValueError("rollout_gif: no states given")
    frames[0].save(
        path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0
    )
    return str(path)


def random_rollout(env, key, steps: int | None = None):
    """Initial state plus ``steps`` states under uniform random actions (time axis first)."""
    steps = env.episode_length if steps is None else steps
    k0, key = jax.random.split(key)
    _, s0 = env.reset(k0)
    dims = jnp.asarray(env.action_dims)

    def body(s, k):
        ka, ks = jax.random.split(k)
        a = jax.random.randint(ka, (env.num_agents,), 0, dims)
        _, s, _, _, _ = env.step(ks, s, a)
        return s, s

    _, traj = jax.lax.scan(body, s0, jax.random.split(key, steps))
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), s0, traj)

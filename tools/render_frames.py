#!/usr/bin/env python3
r"""
Frames of a MuJoCo plant's closed loop, rendered offscreen: one row per gain, one column per time.

For each gain the plant (default the engine's cart-pole) runs one closed loop from its
keyframe with the model's noise (:func:`dc_plant.model.simulation.simulate_closed_loop`,
``--seed``; the same noise for every gain), and every ``--every``-th state is rendered by
MuJoCo's own renderer. The gains: the model's cautious ``K0``
(:func:`dc_designer.core.identification.cautious_gain`), ``K = 0`` (the motor off: the
pole falls and the run stops at its failure set), the final gain of the median seed of an
``iterate`` JSON (``--iterate-json``), and any ``--gain NAME=K``. A row whose loop left the
failure set ends with its last state, labelled.

Needs an OpenGL for offscreen rendering: OSMesa (Debian's ``libosmesa6``) with
``MUJOCO_GL=osmesa``, which this tool sets unless ``MUJOCO_GL`` is set. Not part of
``make test``::

    apt-get install libosmesa6
    python tools/render_frames.py --iterate-json docs/results/data/iterate_mujoco_cartpole.json \
        --out docs/results/mujoco_cartpole_frames.png
"""

import argparse
import json
import os
import sys

os.environ.setdefault('MUJOCO_GL', 'osmesa')
os.environ.setdefault('PYOPENGL_PLATFORM', os.environ['MUJOCO_GL'])

from dc_common.failure import FailureSet  # noqa: E402 (MUJOCO_GL is read on import)
from dc_designer.core.identification import cautious_gain  # noqa: E402
from dc_plant.model.models import make_model  # noqa: E402
from dc_plant.model.simulation import simulate_closed_loop  # noqa: E402
import matplotlib  # noqa: E402
matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402


def median_final_gain(path):
    """Return ``(label, K)``: the final gain of the seed with the median final-gain cost."""
    with open(path) as handle:
        data = json.load(handle)
    per_seed = data['final_gain_evaluation']['per_seed']
    costs = [np.inf if row['median_cost'] is None else row['median_cost'] for row in per_seed]
    order = np.argsort(costs)
    index = int(order[(len(order) - 1) // 2])
    return ('final gain, seed %d\n(median cost %.4f)' % (index, costs[index]),
            np.array(data['final_K'][index], dtype=float))


def render_states(plant, states, width, height):
    """Return one RGB image per state (``x`` about the keyframe), MuJoCo's renderer."""
    model = plant.mj_model
    data = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = (0.0, 0.0, 0.45)
    camera.distance, camera.azimuth, camera.elevation = 2.6, 90.0, -8.0
    # The MJCF files light nothing: MuJoCo's headlight, brighter than its default.
    model.vis.headlight.ambient[:] = 0.45
    model.vis.headlight.diffuse[:] = 0.7
    renderer = mujoco.Renderer(model, height, width)
    images = []
    try:
        for x in states:
            half = plant.n_x // 2
            data.qpos[:] = plant.qpos_eq
            data.qvel[:] = plant.qvel_eq
            data.qpos[plant.qpos_index] += x[:half]
            data.qvel[plant.dof_index] += x[half:]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            images.append(renderer.render().copy())
    finally:
        renderer.close()
    return images


def main(argv=None):
    """Render the frames and write the PNG; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--model', default='mujoco_cartpole')
    parser.add_argument('--iterate-json', help="add the median seed's final gain of this run")
    parser.add_argument('--gain', action='append', default=[], metavar='NAME=K',
                        help='another gain, row-major, e.g. mine=1,30,2,8')
    parser.add_argument('--steps', type=int, default=200, help='control steps (200)')
    parser.add_argument('--every', type=int, default=25, help='render every N-th state (25)')
    parser.add_argument('--seed', type=int, default=7, help='seed of the noise (7)')
    parser.add_argument('--width', type=int, default=240)
    parser.add_argument('--height', type=int, default=200)
    parser.add_argument('--out', required=True, help='the PNG to write')
    args = parser.parse_args(argv)
    plant = make_model(args.model)
    gains = [('K0 (cautious)', cautious_gain(plant)),
             ('K = 0 (motor off)', np.zeros((plant.n_u, plant.n_x)))]
    if args.iterate_json:
        gains.append(median_final_gain(args.iterate_json))
    for item in args.gain:
        name, _, values = item.partition('=')
        gains.append((name, np.array([float(v) for v in values.split(',')]).reshape(
            plant.n_u, plant.n_x)))
    failure = FailureSet.of_model(plant)
    columns = list(range(0, args.steps + 1, args.every))
    figure, axes = plt.subplots(len(gains), len(columns), squeeze=False,
                                figsize=(1.6 * len(columns), 1.5 * len(gains) + 0.4))
    for row, (name, K) in enumerate(gains):
        run = simulate_closed_loop(plant, K, args.steps, np.random.default_rng(args.seed))
        X = run.X[0]
        alive = np.all(np.isfinite(X), axis=1)
        last = int(np.flatnonzero(alive)[-1])
        steps = [min(k, last) for k in columns]
        images = render_states(plant, X[steps], args.width, args.height)
        for column, (k, image) in enumerate(zip(steps, images)):
            axis = axes[row, column]
            axis.imshow(image)
            axis.set_xticks([])
            axis.set_yticks([])
            note = 't = %.1f s' % (k * plant.dt)
            if k == last and not run.stable[0]:
                note += ', failed'
            axis.set_title(note, fontsize=7)
        verdict = 'stayed within its limits' if run.stable[0] else \
            'failed at step %d' % (last + 1)
        axes[row, 0].set_ylabel('%s\n%s' % (name, verdict), fontsize=7)
        print('%s: K = %s, %s' % (name, np.round(K, 4).tolist(), verdict))
    figure.suptitle('%s: one closed loop per gain from the keyframe (noise seed %d; %s)'
                    % (args.model, args.seed, failure.describe()), fontsize=8)
    figure.tight_layout()
    figure.savefig(args.out, dpi=110)
    print('wrote %s' % args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())

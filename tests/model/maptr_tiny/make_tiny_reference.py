"""Make the MapTR-tiny parity fixture with MapTR's own code (run in MapTR's environment).

This is the generator of the files beside it (``README.md`` says what each holds). It runs
hustvl/MapTR at a6872d8, unmodified, on CPU, in the environment that
``shared/fixtures/maptr_nano/SETUP.sh`` builds, and reuses that fixture's generator
(``make_reference.py``) for everything but the weights, the images and the stored subset: the
rig geometry (``lidar2img`` exactly as MapTR's dataset builds it), the inputs, the forward with
its hooks, and the GKT rounding and top-k margin statistics. Weights and images come from seeds
(:mod:`synthetic`), so the fixture stays small and our test rebuilds them.

    MIRROR=<git dir of hustvl/MapTR> WORK=/work/maptr_ref bash shared/fixtures/maptr_nano/SETUP.sh
    MAPTR_SRC=/work/maptr_ref/src \\
    PYTHONPATH=/work/maptr_ref/stubs:/work/maptr_ref/src/mmdetection3d:/work/maptr_ref/src \\
        /work/maptr_ref/venv/bin/python tests/model/maptr_tiny/make_tiny_reference.py \\
        [--nano-fixture shared/fixtures/maptr_nano] [--verify]

``--verify`` reruns every case in a fresh process and prints the largest difference to the stored
outputs instead of writing.
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from synthetic import (  # noqa: E402
    checksum,
    format_entries,
    read_entries,
    synthetic_images,
    synthetic_state_dict,
)

WEIGHT_SEED = 7
BEV_STRIDE = 4
FEAT_CHANNEL_STRIDE = 8
CONFIG = 'projects/configs/maptr/maptr_tiny_r50_24e.py'
CASES = [
    # nuScenes' rig at MapTR-tiny's own input size (1600x900 x 0.5 -> 800x450, padded 800x480)
    dict(rig='nuscenes', img_seed=200, bev_stride=BEV_STRIDE,
         can_bus=dict(pos=(1020.5, 603.2, 0.0), yaw_deg=322.5, accel=(-0.31, 0.12, 9.81),
                      rot_rate=(-0.001, 0.004, -0.118), vel=(8.1, -0.2, 0.0))),
    # another rig: 1920x1080 sensors (-> 960x540, padded 960x544), perturbed pose and intrinsics
    dict(rig='tiny_wide', img_seed=201, bev_stride=BEV_STRIDE,
         can_bus=dict(pos=(88.0, 2411.7, 0.0), yaw_deg=12.25, accel=(0.95, -0.4, 9.78),
                      rot_rate=(0.01, 0.0, 0.21), vel=(2.4, 0.1, 0.0))),
]


def rig_tiny_wide(mr):
    """nuScenes' camera layout on 1920x1080 sensors, every pose and intrinsic perturbed."""
    rs = np.random.RandomState(77)
    width, height = 1920, 1080
    cams = []
    for name, yaw, pos, (f, _, _) in mr.NUSC_CAMS:
        fx = f * width / 1600 * (1 + rs.uniform(-0.05, 0.05))
        cams.append(dict(name=name, yaw=float(yaw + rs.uniform(-4, 4)),
                         pitch_down=float(rs.uniform(-3, 3)), roll=float(rs.uniform(-2, 2)),
                         pos=[float(v) for v in np.array(pos) + rs.uniform(-0.1, 0.1, 3)],
                         fx=float(fx), fy=float(fx * (1 + rs.uniform(-0.01, 0.01))),
                         cx=float(width / 2 + rs.uniform(-30, 30)),
                         cy=float(height / 2 + rs.uniform(-30, 30))))
    return dict(name='nuscenes_layout_perturbed_1920x1080', raw_size=(width, height),
                lidar2ego_yaw=-90.0, lidar2ego_t=[0.96, -0.02, 1.86], cams=cams)


def load_nano_generator(folder: Path):
    """shared/fixtures/maptr_nano/make_reference.py as a module, with the tiny fixture added."""
    sys.path.insert(0, str(folder))
    import make_reference as mr
    mr.FIXTURES['tiny'] = dict(config=CONFIG, seed=WEIGHT_SEED, scale=0.5, cases=CASES,
                               store_ref_points=False)
    mr.RIGS['tiny_wide'] = lambda: rig_tiny_wide(mr)
    return mr


def stored_subset(mr, out, extra, ci):
    """What the fixture keeps of one forward: nano's subset plus subsampled features and rays."""
    stored = mr.select_stored(out, extra, 'tiny', ci)
    feats = stored.pop('img_feats')  # (1, N, d, h, w)
    stored['img_feats_channels'] = np.arange(0, feats.shape[2], FEAT_CHANNEL_STRIDE)
    stored['img_feats_sub'] = feats[:, :, ::FEAT_CHANNEL_STRIDE]
    idx = stored['bev_embed_sub_index']
    stored['reference_points_cam_sub'] = extra['reference_points_cam'][:, :, idx]
    stored['bev_mask_sub'] = extra['bev_mask'][:, :, idx]
    return stored


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--nano-fixture', type=Path,
                        default=HERE.parents[3] / 'shared' / 'fixtures' / 'maptr_nano')
    parser.add_argument('--verify', action='store_true')
    parser.add_argument('--threads', type=int, default=1)
    args = parser.parse_args()
    mr = load_nano_generator(args.nano_fixture.resolve())
    torch.set_num_threads(args.threads)
    torch.manual_seed(WEIGHT_SEED)
    _, model = mr.build(CONFIG)
    model.eval()
    own = model.state_dict()
    entries = [(k, tuple(v.shape), str(v.dtype).removeprefix('torch.')) for k, v in own.items()]
    if args.verify:
        assert read_entries((HERE / 'state_dict_keys.txt').read_text()) == entries
    else:
        (HERE / 'state_dict_keys.txt').write_text(format_entries(entries))
    state = synthetic_state_dict(entries, WEIGHT_SEED)
    model.load_state_dict(state, strict=True)
    info = dict(maptr_commit=mr.MAPTR_COMMIT, config=CONFIG, torch=torch.__version__,
                threads=args.threads, weight_seed=WEIGHT_SEED, weights_abs_sum=checksum(state),
                state_dict_entries=len(entries),
                parameters=sum(p.numel() for p in model.parameters()), cases={})
    for ci, spec in enumerate(CASES):
        case, metas = mr.make_case('tiny', ci)
        n, h, w = case['img_u8'].shape[:3]
        images = synthetic_images(spec['img_seed'], n, h, w)
        case['img_u8'] = images.numpy()
        img, meta = mr.case_to_model_inputs(case, metas)
        start = time.time()
        out, extra, _ = mr.run_forward(model, img, meta, 'tiny')
        seconds = time.time() - start
        stored = stored_subset(mr, out, extra, ci)
        if args.verify:
            old = dict(np.load(HERE / f'outputs_case_{ci}.npz'))
            diffs = {k: float(np.abs(old[k].astype(np.float64) - v.astype(np.float64)).max())
                     for k, v in stored.items()}
            print(f'case_{ci}: max abs diff per array {json.dumps(diffs, indent=1)}')
            continue
        feat_hw = out['img_feats'].shape[-2:]
        info['cases'][f'case_{ci}'] = dict(
            rig=metas['rig']['name'], img_seed=spec['img_seed'], image_hw=[h, w],
            padded_hw=[int(v) for v in case['img_shape'][0][:2]], feat_hw=list(feat_hw),
            images_abs_sum=checksum([images]), forward_seconds=round(seconds, 1),
            gkt=mr.gkt_rounding_stats(extra['reference_points_cam'], extra['bev_mask'], feat_hw),
            topk=mr.topk_gaps(out),
            stats={k: mr.stats(v) for k, v in out.items()})
        inputs = {k: v for k, v in case.items() if k != 'img_u8'}
        np.savez_compressed(HERE / f'case_{ci}.npz', **inputs)
        np.savez_compressed(HERE / f'outputs_case_{ci}.npz', **stored)
        print(f'case_{ci}: {seconds:.1f} s, gkt margin {info["cases"][f"case_{ci}"]["gkt"]}')
    if not args.verify:
        (HERE / 'fixture_info.json').write_text(json.dumps(info, indent=1) + '\n')


if __name__ == '__main__':
    os.environ.setdefault('MAPTR_SRC', '/work/maptr_ref/src')
    main()

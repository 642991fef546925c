"""Internal consistency of the synthetic tables, reproducibility, and the tables-only fast path."""
import hashlib
import json

import numpy as np
import pytest

from bevstack.datasets.synthetic import generate_world, split_scene_names
from bevstack.datasets.synthetic.core.tables import TABLES


def _load(root, version):
    return {name: json.loads((root / version / f'{name}.json').read_text()) for name in TABLES}


def _check_chain(records, group_key):
    """prev/next form one linked list per group, in order, with no dangling tokens."""
    by_token = {r['token']: r for r in records}
    heads = [r for r in records if r['prev'] == '']
    seen = 0
    for head in heads:
        cur = head
        while True:
            seen += 1
            if cur['next'] == '':
                break
            nxt = by_token[cur['next']]
            assert nxt['prev'] == cur['token'] and nxt[group_key] == cur[group_key]
            cur = nxt
    assert seen == len(records)


def test_tokens_and_links_consistent(synthetic_root, synthetic_version):
    tab = _load(synthetic_root, synthetic_version)
    for name in TABLES:
        toks = [r['token'] for r in tab[name]]
        assert len(toks) == len(set(toks)), name
    samples = {r['token']: r for r in tab['sample']}
    _check_chain(tab['sample'], 'scene_token')
    for scene in tab['scene']:
        first, last = samples[scene['first_sample_token']], samples[scene['last_sample_token']]
        assert first['prev'] == '' and last['next'] == '' and first['scene_token'] == scene['token']
        n = sum(r['scene_token'] == scene['token'] for r in tab['sample'])
        assert n == scene['nbr_samples']
        times = sorted(r['timestamp'] for r in tab['sample'] if r['scene_token'] == scene['token'])
        assert np.allclose(np.diff(times), 500000)  # 2 Hz key frames
    anns = tab['sample_annotation']
    _check_chain(anns, 'instance_token')
    ann_by_tok = {a['token']: a for a in anns}
    for inst in tab['instance']:
        members = [a for a in anns if a['instance_token'] == inst['token']]
        assert len(members) == inst['nbr_annotations']
        assert ann_by_tok[inst['first_annotation_token']]['prev'] == ''
        assert ann_by_tok[inst['last_annotation_token']]['next'] == ''
    sensors = {r['token']: r for r in tab['calibrated_sensor']}
    poses = {r['token'] for r in tab['ego_pose']}
    for sd in tab['sample_data']:
        assert sd['sample_token'] in samples and sd['ego_pose_token'] in poses
        assert sd['calibrated_sensor_token'] in sensors
    vis = {r['token'] for r in tab['visibility']}
    attrs = {r['token'] for r in tab['attribute']}
    for a in anns:
        assert a['visibility_token'] in vis and set(a['attribute_tokens']) <= attrs
        assert a['sample_token'] in samples and min(a['size']) > 0


def test_same_seed_same_world(tmp_path):
    kwargs = dict(scenes=2, samples_per_scene=2, image_size=(96, 54), with_depth=True, agents_per_scene=15,
                  progress=False)
    digests = []
    for run, seed, workers in (('a', 0, 1), ('b', 0, 2), ('c', 1, 1)):  # b: rendered in 2 processes
        root = generate_world(tmp_path / run, seed=seed, workers=workers, **kwargs)
        files = sorted(p for p in root.rglob('*') if p.is_file())
        digests.append({str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest() for p in files})
    assert digests[0] == digests[1]
    assert any(k.endswith('.jpg') for k in digests[0]) and any(k.endswith('.pcd.bin') for k in digests[0])
    assert digests[0] != digests[2]


def test_scene_names_fill_splits_in_proportion():
    from nuscenes.utils import splits
    names = split_scene_names('v1.0-mini', 10)
    assert names == splits.mini_train + splits.mini_val
    names = split_scene_names('v1.0-trainval', 20)
    assert sum(n in splits.val for n in names) == 4 and len(set(names)) == 20  # 20 * 150 / 850


def test_held_out_val_world_shares_no_scene_with_the_first(tmp_path):
    from nuscenes.utils import splits
    assert split_scene_names('v1.0-trainval', 3, split='val') == splits.val[:3]
    kwargs = dict(samples_per_scene=2, render=False, agents_per_scene=12, progress=False)
    first = _load(generate_world(tmp_path / 'a', scenes=3, **kwargs), 'v1.0-mini')
    held = _load(generate_world(tmp_path / 'b', version='v1.0-trainval', scenes=2, split='val',
                                scene_offset=3, **kwargs), 'v1.0-trainval')
    assert [r['name'] for r in held['scene']] == splits.val[:2]
    # scene i of the held-out world is simulated as scene 3 + i: its own clock and log, new agents
    logs = {r['logfile'] for r in first['log']}
    assert not logs & {r['logfile'] for r in held['log']}
    assert not {r['timestamp'] for r in first['sample']} & {r['timestamp'] for r in held['sample']}
    assert not {tuple(a['translation']) for a in first['sample_annotation']} & \
        {tuple(a['translation']) for a in held['sample_annotation']}
    with pytest.raises(ValueError, match='val list has only'):
        split_scene_names('v1.0-mini', 3, split='val')
    with pytest.raises(ValueError, match=r'--rooms 20: v1.0-mini has only 10 .*--version v1.0-trainval'):
        split_scene_names('v1.0-mini', 20)


def test_parallel_simulation_matches_serial(tmp_path):
    kwargs = dict(scenes=8, samples_per_scene=2, render=False, agents_per_scene=12, progress=False)
    tables = []
    for workers in (1, 2):
        root = generate_world(tmp_path / str(workers), workers=workers, **kwargs)
        tables.append((root / 'v1.0-mini' / 'sample_annotation.json').read_bytes())
    assert tables[0] == tables[1]

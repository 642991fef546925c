"""tools/benchmark_parts.py: it drives the bevstack/benchmarks/ scripts by name and names the choices."""
import importlib.util
import json
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPEC = importlib.util.spec_from_file_location('benchmark_parts_tool', os.path.join(ROOT, 'tools', 'benchmark_parts.py'))
parts = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(parts)


def test_attention_benchmark_runs_through_the_dispatcher(capsys):
    row = parts.main(['attention', '--tokens', '64', '--dims', '16', '--heads', '2'])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == row
    assert row['standard_gflops'] == pytest.approx(row['standard_formula_gflops'])
    assert row['quantify_gflops'] < row['standard_gflops']


@pytest.mark.parametrize('argv', [[], ['attn']])
def test_an_unknown_benchmark_names_the_choices(argv):
    with pytest.raises(SystemExit, match='attention, temporal, raycast'):
        parts.main(argv)

"""tools/print_config.py prints the merged config with overrides."""
import os
import subprocess
import sys
import textwrap

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_print_config_applies_overrides(tmp_path):
    (tmp_path / 'base.py').write_text("model = dict(type='Net', depth=50)\n")
    cfg = tmp_path / 'exp.py'
    cfg.write_text(textwrap.dedent("""
        _base_ = 'base.py'
        model = dict(width=2)
    """))
    out = subprocess.run([sys.executable, os.path.join(ROOT, 'tools', 'print_config.py'), str(cfg),
                          '--cfg-options', 'model.depth=18'],
                         capture_output=True, text=True, check=True).stdout
    assert "model = {'type': 'Net', 'depth': 18, 'width': 2}" in out


def test_print_config_reports_bad_file(tmp_path):
    cfg = tmp_path / 'bad.py'
    cfg.write_text("x = (\n")
    proc = subprocess.run([sys.executable, os.path.join(ROOT, 'tools', 'print_config.py'),
                           str(cfg)], capture_output=True, text=True)
    assert proc.returncode == 2 and 'bad.py, line 1' in proc.stderr

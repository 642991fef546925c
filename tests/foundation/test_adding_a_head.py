"""docs/adding_a_head.md, step by step, from a temporary folder outside the package."""
import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DOC = os.path.join(ROOT, 'docs', 'adding_a_head.md')


def python_blocks(text):
    return re.findall(r'```python\n(.*?)```', text, flags=re.S)


def test_user_head_from_own_file_via_custom_imports(tmp_path):
    head_src, config_src, test_src = python_blocks(open(DOC).read())
    project = tmp_path / 'my_project'
    (project / 'my_heads').mkdir(parents=True)
    (project / 'configs').mkdir()
    (project / 'my_heads' / '__init__.py').write_text('')
    (project / 'my_heads' / 'center_head.py').write_text(head_src)
    tiny = os.path.join(ROOT, 'configs', 'quantify', 'quantify_r18_synthetic_tiny.py')
    assert os.path.isfile(tiny)
    config_src = config_src.replace('/path/to/bevstack/configs/quantify/quantify_r18_synthetic_tiny.py', tiny)
    (project / 'configs' / 'tiny_with_centers.py').write_text(config_src)
    (project / 'check_head.py').write_text(test_src + "\nprint('HEAD-OK', sorted(losses))\n")

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(project), ROOT]))
    proc = subprocess.run([sys.executable, 'check_head.py'], cwd=project, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert 'HEAD-OK' in proc.stdout
    assert "'center.loss_center'" in proc.stdout and "'det.loss_heatmap'" in proc.stdout

    # A typo in the user's type name names the closest registered head.
    (project / 'configs' / 'typo.py').write_text(config_src.replace("type='BEVCenterHead'",
                                                                     "type='BEVCentreHead'"))
    typo = test_src.replace('tiny_with_centers.py', 'typo.py')
    (project / 'check_typo.py').write_text(typo)
    proc = subprocess.run([sys.executable, 'check_typo.py'], cwd=project, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert "'BEVCentreHead' is not registered" in proc.stderr and "'BEVCenterHead'" in proc.stderr

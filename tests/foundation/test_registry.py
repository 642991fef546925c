"""Registry: register/get/build, duplicates, suggestions and config paths in errors."""
import pytest

from bevstack.config import Config
from bevstack.registry import BuildError, Registry


@pytest.fixture()
def family():
    root = Registry('model')
    return root, Registry('head', parent=root), Registry('attention', parent=root)


def test_register_get_build_and_listing(family):
    root, heads, _ = family

    @heads.register_module()
    class SegHead:
        def __init__(self, channels, scale=1.0):
            self.channels, self.scale = channels, scale

    def make_thing(size):
        return ('thing', size)

    heads.register_module(name='Thing', module=make_thing)
    assert heads.get('SegHead') is SegHead and 'SegHead' in heads and 'SegHead' in root
    assert heads.list() == ['SegHead', 'Thing'] and len(heads) == 2
    built = root.build(dict(type='SegHead', channels=8), scale=2.0)
    assert (built.channels, built.scale) == (8, 2.0)
    assert root.build(dict(type='SegHead', channels=8, scale=3.0), scale=2.0).scale == 3.0
    assert heads.build(dict(type='Thing', size=3)) == ('thing', 3)
    assert isinstance(heads.build(dict(type=SegHead, channels=1)), SegHead)  # a class as type


def test_duplicate_name_is_an_error_unless_forced(family):
    root, heads, attn = family

    @heads.register_module()
    class Dup:
        pass

    with pytest.raises(KeyError, match="'Dup' is already registered in registry 'head'"):
        attn.register_module(name='Dup', module=type('Other', (), {}))
    replacement = attn.register_module(name='Dup', force=True, module=type('Other', (), {}))
    assert root.get('Dup') is replacement and 'Dup' not in heads.list()


def test_unknown_type_names_registry_closest_names_and_custom_imports(family):
    root, heads, _ = family
    heads.register_module(name='BEVMapSegHead', module=type('BEVMapSegHead', (), {}))
    heads.register_module(name='GRUMotionHead', module=type('GRUMotionHead', (), {}))
    with pytest.raises(KeyError) as info:
        root.build(dict(type='BEVMapSegHaed'))
    msg = str(info.value)
    assert "'BEVMapSegHaed' is not registered in registry 'model'" in msg
    assert "Did you mean: 'BEVMapSegHead'" in msg
    assert 'custom_imports' in msg


def test_missing_type_and_non_dict(family):
    root, _, _ = family
    with pytest.raises(KeyError, match="no 'type' key"):
        root.build(dict(channels=3), _path='model.neck')
    with pytest.raises(TypeError, match='must be a dict'):
        root.build(['type', 'X'])


def test_nested_failing_build_names_the_config_path(family):
    root, heads, attn = family

    @attn.register_module()
    class Attention:
        def __init__(self, embed_dims, num_heads):
            if embed_dims % num_heads:
                raise ValueError(f'embed_dims {embed_dims} not divisible by {num_heads} heads')

    @heads.register_module()
    class DetHead:
        def __init__(self, transformer):
            self.transformer = attn.build(transformer)

    cfg = Config({'model': {'type': 'DetHead',
                            'transformer': {'type': 'Attention', 'embed_dims': 10, 'num_heads': 3}}})
    with pytest.raises(BuildError) as info:
        root.build(cfg.model)
    msg = str(info.value)
    assert "registry 'attention' failed to build type 'Attention'" in msg
    assert "config path 'model.transformer'" in msg and 'not divisible' in msg

    cfg = Config({'model': {'type': 'DetHead', 'transformer': {'type': 'Attention', 'dims': 1}}})
    with pytest.raises(BuildError, match=r"model\.transformer.*unexpected keyword argument 'dims'"
                                         r".*Signature: Attention\(embed_dims, num_heads\)"):
        root.build(cfg.model)


def test_framework_registries_form_one_model_family():
    from bevstack.registry import ATTENTION, HEADS, MODELS, METRICS
    assert HEADS.root is MODELS and ATTENTION.parent is MODELS
    assert METRICS.root is METRICS

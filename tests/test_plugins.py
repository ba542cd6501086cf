import importlib.metadata
import sys
import types

import pytest

from priorpose.errors import ConfigError, UnknownBackendError
from priorpose.plugin import BuildContext, Registry, build_components, hookimpl
from priorpose.plugin import manager as manager_mod


def _fake_plugin_module(name: str, backend_name: str) -> types.ModuleType:
    mod = types.ModuleType(name)

    @hookimpl
    def priorpose_register_backends(registry):
        registry.register(backend_name, lambda context, scale=1.0: ("built", scale),
                          description="fake")

    mod.priorpose_register_backends = priorpose_register_backends
    return mod


@pytest.fixture
def fake_entry_points(monkeypatch):
    """Install fake ``priorpose`` entry points, as pluggy's own tests do."""
    installed: list[str] = []

    def install(eps: dict[str, types.ModuleType | str]):
        points = []
        for ep_name, mod in eps.items():
            if isinstance(mod, types.ModuleType):
                sys.modules[mod.__name__] = mod
                installed.append(mod.__name__)
                value = mod.__name__
            else:
                value = mod
            points.append(importlib.metadata.EntryPoint(ep_name, value, "priorpose"))

        def entry_points(group=None):
            return [p for p in points if group in (None, p.group)]

        monkeypatch.setattr(manager_mod.importlib.metadata, "entry_points", entry_points)

    try:
        yield install
    finally:
        for name in installed:
            sys.modules.pop(name, None)


def test_registry_build_and_errors():
    reg = Registry("backend")
    reg.register("a", lambda context, k=3: k * 2, description="x")
    assert reg.build("a", {"k": 5}, BuildContext()) == 10
    with pytest.raises(ConfigError, match=r"unknown parameter\(s\) \['j'\].*Valid: \['k'\]"):
        reg.build("a", {"j": 1}, BuildContext())
    with pytest.raises(UnknownBackendError, match=r"backend 'b' does not exist. Available: \['a'\]"):
        reg.get("b")
    with pytest.raises(ConfigError, match="already registered"):
        reg.register("a", lambda context: None)


def test_entry_point_plugin_registers(fake_entry_points):
    fake_entry_points({"fakeplug": _fake_plugin_module("fake_pp_plugin", "fakebackend")})
    comps = build_components(disabled=set())
    assert "fakebackend" in comps.backends
    assert comps.backends.get("fakebackend").plugin == "fakeplug"
    assert comps.backends.build("fakebackend", {"scale": 2.0}, BuildContext()) == ("built", 2.0)
    # built-ins register through the same hooks
    assert "tabletop" in comps.segmenters


def test_broken_plugins_are_reported_not_fatal(fake_entry_points):
    bad = types.ModuleType("bad_pp_plugin")

    @hookimpl
    def priorpose_register_backends(registry):
        registry.register("half", lambda context: None)
        raise RuntimeError("boom")

    bad.priorpose_register_backends = priorpose_register_backends
    fake_entry_points({
        "missing": "no_such_module_xyz",
        "bad": bad,
        "good": _fake_plugin_module("good_pp_plugin", "goodbackend"),
    })
    comps = build_components(disabled=set())
    failed = {f.plugin: f for f in comps.failures}
    assert "missing" in failed and failed["missing"].stage == "import"
    assert "bad" in failed and "boom" in failed["bad"].error
    assert "half" not in comps.backends  # a half-registered plugin leaves nothing behind
    assert "goodbackend" in comps.backends


def test_disable_plugins_by_env(fake_entry_points, monkeypatch):
    fake_entry_points({"good": _fake_plugin_module("good_pp_plugin2", "goodbackend2")})
    monkeypatch.setenv("PRIORPOSE_DISABLE_PLUGINS", "good, priorpose.segment.plugin")
    comps = build_components()
    assert "goodbackend2" not in comps.backends
    assert "tabletop" not in comps.segmenters
    assert set(comps.blocked) == {"good", "priorpose.segment.plugin"}


def test_real_geometric_plugin_is_installed():
    """The plugin under plugins/ is a separate package found only through its entry point."""
    eps = [ep.name for ep in importlib.metadata.entry_points(group="priorpose")]
    assert "geometric" in eps
    comps = build_components(disabled=set())
    assert "geometric" in comps.backends
    assert comps.backends.get("geometric").plugin == "geometric"


def test_config_factory_checks_names_and_keeps_dataclass_defaults():
    import dataclasses

    from priorpose.plugin import config_factory

    @dataclasses.dataclass(frozen=True)
    class Cfg:
        k: int = 3
        dists: tuple[float, ...] = (0.1, 0.2)

    reg = Registry("refiner")
    reg.register("c", config_factory(Cfg, lambda context, cfg: cfg))
    assert reg.get("c").parameters() == ["k", "dists"]
    assert reg.build("c", {}, BuildContext()) == Cfg()
    assert reg.build("c", {"dists": [0.5]}, BuildContext()).dists == (0.5,)
    with pytest.raises(ConfigError, match=r"\['kk'\].*Valid: \['k', 'dists'\]"):
        reg.build("c", {"kk": 1}, BuildContext())

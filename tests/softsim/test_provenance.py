"""softsim.provenance: the versions and the device a result records, without importing torch or Warp."""

from __future__ import annotations

import importlib.metadata
import platform
import subprocess
import sys
import types

from softsim import provenance as prov

KEYS = {"softsim", "warp", "torch", "numpy", "python", "platform"}


def test_versions_are_the_installed_distributions():
    v = prov.versions()
    assert set(v) == KEYS
    for key, distribution in (("softsim", "softsim"), ("warp", "warp-lang"), ("torch", "torch"), ("numpy", "numpy")):
        assert v[key] == importlib.metadata.version(distribution), key
    assert v["python"] == platform.python_version() and v["platform"] == platform.platform()


def test_a_missing_distribution_is_none(monkeypatch):
    real = importlib.metadata.version

    def version(name):
        if name == "torch":
            raise importlib.metadata.PackageNotFoundError(name)
        return real(name)

    monkeypatch.setattr(prov.importlib.metadata, "version", version)
    v = prov.versions()
    assert v["torch"] is None and v["numpy"] == real("numpy")


def test_provenance_adds_the_device_and_no_card_name_on_the_cpu():
    p = prov.provenance("cpu")
    assert set(p) == KEYS | {"device", "device_name"}
    assert p["device"] == "cpu" and p["device_name"] is None
    assert {k: p[k] for k in KEYS} == prov.versions()


def _fake_torch(get_device_name):
    return types.SimpleNamespace(cuda=types.SimpleNamespace(is_available=lambda: True, get_device_name=get_device_name))


def test_a_cuda_device_is_named_by_torch_when_it_can_and_none_when_it_fails(monkeypatch):
    monkeypatch.delitem(sys.modules, "warp", raising=False)
    asked = []
    monkeypatch.setitem(sys.modules, "torch", _fake_torch(lambda i: asked.append(i) or "Card X"))
    assert prov.provenance("cuda:1")["device_name"] == "Card X" and asked == [1]

    def broken(_index):
        raise RuntimeError("CUDA driver initialization failed")

    monkeypatch.setitem(sys.modules, "torch", _fake_torch(broken))
    p = prov.provenance("cuda:0")
    assert p["device"] == "cuda:0" and p["device_name"] is None


def test_versions_import_neither_torch_nor_warp():
    code = (
        "import sys, json; from softsim.provenance import provenance, versions; versions(); provenance('cuda:0'); "
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'warp'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_an_odd_device_name_gives_no_card_name_and_no_error():
    assert prov.provenance("cuda:x")["device_name"] is None

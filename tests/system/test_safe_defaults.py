"""Safe defaults: loopback-only networking, opt-in TLS and access control, no unsafe code.

Zenoh listens on 127.0.0.1 with multicast scouting off unless the configuration says
otherwise; TLS and access control are configuration, checked in the generated Zenoh
config; the Foxglove live view binds to 127.0.0.1. The source scan walks the syntax tree
(comments and docstrings cannot trip it) for pickle, eval/exec, unsafe YAML and shells.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from optctl.app.registry import Config
from optctl.core.config import load_text
from optctl.core.errors import UserError
from optctl.core.robot import RobotProfile
from robot_io.transport import TransportParams, zenoh_config

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("optctl", "planning", "perception", "robot_io")


def _get(config, key: str):
    return json.loads(config.get_json(key))


# ----------------------------------------------------------------------------- Zenoh


def test_zenoh_defaults_are_loopback_without_scouting():
    params = Config().transport
    config = zenoh_config(params)
    listen = _get(config, "listen/endpoints")
    assert listen == ["tcp/127.0.0.1:7447"]
    assert all("127.0.0.1" in endpoint or "[::1]" in endpoint for endpoint in listen)
    assert _get(config, "scouting/multicast/enabled") is False
    assert _get(config, "connect/endpoints") == []
    assert _get(config, "mode") == "peer"
    assert params.tls_root_ca == "" and params.access_control == ""
    assert _get(config, "access_control/enabled") is not True


def test_zenoh_multi_machine_settings_come_from_the_config_file(tmp_path):
    acl = tmp_path / "acl.json5"
    acl.write_text("""{
      // optctl's topics only, and only on the robot's wired interface
      enabled: true,
      default_permission: "deny",
      rules: [{id: "optctl", messages: ["put", "declare_subscriber"],
               flows: ["egress", "ingress"], permission: "allow", key_exprs: ["optctl/**"]}],
      subjects: [{id: "lan", interfaces: ["eth0"]}],
      policies: [{rules: ["optctl"], subjects: ["lan"]}],
    }""")
    text = f"""
transport:
  listen: ["tls/192.168.1.10:7447"]
  connect: ["tls/192.168.1.20:7447"]
  tls_root_ca: {tmp_path / "ca.pem"}
  tls_certificate: {tmp_path / "robot.pem"}
  tls_private_key: {tmp_path / "robot.key"}
  access_control: {acl}
"""
    params = load_text(text, Config, base=Config()).transport
    config = zenoh_config(params)
    assert _get(config, "listen/endpoints") == ["tls/192.168.1.10:7447"]
    assert _get(config, "scouting/multicast/enabled") is False  # still off
    assert _get(config, "transport/link/tls/root_ca_certificate") == str(tmp_path / "ca.pem")
    assert _get(config, "transport/link/tls/enable_mtls") is True
    assert _get(config, "transport/link/tls/listen_private_key") == str(tmp_path / "robot.key")
    assert _get(config, "access_control/enabled") is True
    assert _get(config, "access_control/default_permission") == "deny"
    assert _get(config, "access_control/rules")[0]["key_exprs"] == ["optctl/**"]


def test_zenoh_access_control_file_errors_are_user_errors(tmp_path):
    with pytest.raises(UserError, match="cannot read"):
        zenoh_config(TransportParams(access_control=str(tmp_path / "missing.json5")))
    bad = tmp_path / "bad.json5"
    bad.write_text("{enabled: true, rulez: []}")
    with pytest.raises(UserError, match="rulez"):
        zenoh_config(TransportParams(access_control=str(bad)))


# ----------------------------------------------------------------------------- Foxglove


def _listening(port: int) -> set[str]:
    """Local addresses (hex, as /proc/net/tcp* shows them) listening on ``port``."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            local, state = row.split()[1], row.split()[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
                found.add(address)
    return found


def test_foxglove_binds_to_loopback_by_default():
    import inspect

    from optctl.app.live_view import FoxgloveView

    assert inspect.signature(FoxgloveView).parameters["host"].default == "127.0.0.1"
    view = FoxgloveView(RobotProfile(), port=0)
    try:
        addresses = _listening(view.port)
    finally:
        view.close()
    if not Path("/proc/net/tcp").exists():
        pytest.skip("no /proc/net/tcp to read the bound address from")
    assert addresses == {"0100007F"}  # 127.0.0.1, little-endian hex; nothing else


# ----------------------------------------------------------------------------- source scan

UNSAFE_MODULES = {"pickle", "cPickle", "_pickle", "dill", "shelve", "marshal", "cloudpickle"}
UNSAFE_YAML = {"unsafe_load", "unsafe_load_all", "full_load", "full_load_all"}
SAFE_LOADERS = {"SafeLoader", "CSafeLoader", "BaseLoader"}


def _name(node: ast.AST) -> str:
    """Dotted name of a call target (``yaml.load``, ``np.load``), '' if not a plain name."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        inner = _name(node.value)
        return f"{inner}.{node.attr}" if inner else node.attr
    return ""


def unsafe_uses(source: str) -> list[tuple[int, str]]:
    """(line, what) for every unsafe construct in a module's syntax tree."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, f"import {a.name}") for a in node.names
                      if a.name.split(".")[0] in UNSAFE_MODULES]
        elif isinstance(node, ast.ImportFrom) and node.module \
                and node.module.split(".")[0] in UNSAFE_MODULES:
            found.append((node.lineno, f"from {node.module} import"))
        elif isinstance(node, ast.Call):
            name = _name(node.func)
            keywords = {k.arg: k.value for k in node.keywords}
            dangerous = name in ("eval", "exec", "builtins.eval", "builtins.exec", "os.system",
                                 "os.popen", "__import__") or (
                name.startswith("yaml.") and name.rsplit(".", 1)[-1] in UNSAFE_YAML)
            if dangerous:
                found.append((node.lineno, f"{name}()"))
            elif name in ("yaml.load", "yaml.load_all"):
                loader = keywords.get("Loader", node.args[1] if len(node.args) > 1 else None)
                if loader is None or _name(loader).rsplit(".", 1)[-1] not in SAFE_LOADERS:
                    found.append((node.lineno, f"{name}() without SafeLoader"))
            shell = keywords.get("shell")
            if shell is not None and not (isinstance(shell, ast.Constant)
                                          and shell.value is False):
                found.append((node.lineno, f"{name}(shell=...)"))
            allow = keywords.get("allow_pickle")
            if allow is not None and not (isinstance(allow, ast.Constant)
                                          and allow.value is False):
                found.append((node.lineno, f"{name}(allow_pickle=...)"))
    return found


def test_source_scan_catches_what_it_should():
    bad = '''
import pickle
from dill import loads
import yaml, subprocess, numpy as np
yaml.load(text)
yaml.load(text, Loader=yaml.Loader)
yaml.unsafe_load(text)
eval("1")
exec(code)
subprocess.run("ls", shell=True)
np.load("x.npy", allow_pickle=True)
'''
    assert len(unsafe_uses(bad)) == 9
    good = '''
"""Never use pickle, eval() or yaml.load(text) here."""
import yaml  # not pickle
yaml.load(text, Loader=yaml.SafeLoader)
yaml.safe_load(text)
yaml.compose(text, Loader=yaml.SafeLoader)
subprocess.run(["ls"], shell=False)
np.load("x.npy")
model.eval()
'''
    assert unsafe_uses(good) == []


def test_no_pickle_eval_unsafe_yaml_or_shell_in_the_stack():
    files = [path for package in PACKAGES for path in sorted((REPO / package).rglob("*.py"))]
    assert len(files) > 50
    problems = [f"{path.relative_to(REPO)}:{line}: {what}"
                for path in files for line, what in unsafe_uses(path.read_text())]
    assert problems == []

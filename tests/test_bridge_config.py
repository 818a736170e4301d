"""Zenoh configuration building and the bridge TOML settings."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from bridge.errors import BridgeError
from bridge.settings import load_bridge_config
from bridge.zsession import ZenohSettings, build_config


def _get(cfg: object, key: str) -> object:
    return json.loads(cfg.get_json(key))  # type: ignore[attr-defined]


def test_default_peer_config_is_loopback_without_scouting() -> None:
    cfg = build_config(ZenohSettings(connect=("tcp/127.0.0.1:7000",)))
    assert _get(cfg, "mode") == "peer"
    assert _get(cfg, "scouting/multicast/enabled") is False
    assert _get(cfg, "scouting/gossip/enabled") is False
    assert _get(cfg, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(cfg, "connect/endpoints") == ["tcp/127.0.0.1:7000"]
    assert _get(cfg, "transport/link/tx/lease") == 1000


def test_router_and_client_modes() -> None:
    r = build_config(ZenohSettings(mode="router", listen=("tcp/0.0.0.0:7447",)))
    assert _get(r, "mode") == "router" and _get(r, "listen/endpoints") == ["tcp/0.0.0.0:7447"]
    c = build_config(ZenohSettings(mode="client", connect=("tcp/10.0.0.2:7447",)))
    assert _get(c, "mode") == "client"


def test_config_file_pass_through_and_overrides(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text(
        '{ mode: "peer", // a comment\n  listen: { endpoints: ["tcp/127.0.0.1:7999"] },\n'
        "  transport: { link: { tx: { lease: 3000 } } } }\n"
    )
    cfg = build_config(ZenohSettings(config_path=f))
    assert _get(cfg, "listen/endpoints") == ["tcp/127.0.0.1:7999"]
    assert _get(cfg, "transport/link/tx/lease") == 3000  # the file wins over our defaults
    cfg2 = build_config(ZenohSettings(config_path=f, connect=("tcp/127.0.0.1:8000",)))
    assert _get(cfg2, "connect/endpoints") == ["tcp/127.0.0.1:8000"]


@pytest.mark.parametrize(
    "settings",
    [
        ZenohSettings(connect=("127.0.0.1:7000",)),
        ZenohSettings(mode="sidecar"),
        ZenohSettings(config_path=Path("/nonexistent/z.json5")),
    ],
)
def test_bad_zenoh_settings_are_bridge_errors(settings: ZenohSettings) -> None:
    with pytest.raises(BridgeError):
        build_config(settings)


def test_bad_json5_file_is_bridge_error(tmp_path: Path) -> None:
    f = tmp_path / "bad.json5"
    f.write_text("{ mode: ")
    with pytest.raises(BridgeError):
        build_config(ZenohSettings(config_path=f))


def test_bridge_settings_defaults_and_overrides(tmp_path: Path) -> None:
    d = load_bridge_config()
    assert (d.bridge.vehicle, d.bridge.stale_limit_s, d.zenoh.lease_ms) == ("ego", 0.5, 1000)
    f = tmp_path / "b.toml"
    f.write_text("[bridge]\nstale_limit_s = 0.25\nvehicle = 'car-2'\n")
    c = load_bridge_config(f)
    assert (c.bridge.vehicle, c.bridge.stale_limit_s) == ("car-2", 0.25)
    assert d.bridge.driver_state_schema == 2  # the vision side publishes schema 2 unless told otherwise
    f.write_text("[bridge]\ndriver_state_schema = 1\n")
    assert load_bridge_config(f).bridge.driver_state_schema == 1
    for text in (
        "[bridge]\ndriver_state_schema = 3\n",
        "[bridge]\nstale = 1\n",
        "[nope]\n",
        "[bridge]\nstale_limit_s = 'x'\n",
        "[bridge]\nstale_limit_s = -1.0\n",
        "[bridge]\nvehicle = 'a/b'\n",
        "[bridge\n",
    ):
        f.write_text(text)
        with pytest.raises(BridgeError):
            load_bridge_config(f)


def test_lone_processes_meet_on_the_default_endpoint() -> None:
    import argparse

    from bridge.cli.arguments import add_zenoh_arguments
    from bridge.cli.options import zenoh_options
    from bridge.zsession import DEFAULT_ENDPOINT, settings_from_options

    def settings_from_args(args: argparse.Namespace, role: str = "") -> ZenohSettings:
        return settings_from_options(zenoh_options(args), role=role)

    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    none = p.parse_args([])
    assert settings_from_args(none, role="controller").listen == (DEFAULT_ENDPOINT,)
    assert settings_from_args(none, role="vision").connect == (DEFAULT_ENDPOINT,)
    with pytest.raises(BridgeError, match="refusing an unauthenticated"):  # no credentials: loopback only
        settings_from_args(p.parse_args(["--connect", "tcp/10.1.1.1:7447"]), role="controller")
    given = p.parse_args(["--connect", "tcp/10.1.1.1:7447", "--insecure"])
    s = settings_from_args(given, role="controller")
    assert s.listen == () and s.connect == ("tcp/10.1.1.1:7447",)
    client = p.parse_args(["--mode", "client"])
    assert settings_from_args(client, role="controller").listen == ()
    assert settings_from_args(p.parse_args(["--lease-ms", "250"])).lease_ms == 250
    with pytest.raises(BridgeError):
        settings_from_args(p.parse_args(["--lease-ms", "0"]))


def test_bridge_settings_print_as_commented_toml_that_loads_back(tmp_path: Path) -> None:
    from bridge.settings import BridgeConfig, config_to_toml

    text = config_to_toml(load_bridge_config(overrides=["bridge.stale_limit_s=0.3"]))
    assert "[ms] [1, inf)" in text.split("lease_ms = 1000", 1)[1].splitlines()[0]
    f = tmp_path / "printed.toml"
    f.write_text(text)
    assert load_bridge_config(f).bridge.stale_limit_s == 0.3
    assert load_bridge_config(f).zenoh == BridgeConfig().zenoh


def test_zenoh_config_env_is_the_default_configuration(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Zenoh's convention: $ZENOH_CONFIG names the configuration file when --zenoh-config is not given."""
    from bridge.cli import build_parser
    from bridge.cli.options import zenoh_options
    from bridge.zsession import settings_from_options

    def settings_from_args(args: argparse.Namespace, role: str = "") -> ZenohSettings:
        return settings_from_options(zenoh_options(args), role=role)

    env_file, flag_file = tmp_path / "env.json5", tmp_path / "flag.json5"
    env_file.write_text(
        '{ listen: { endpoints: ["tcp/127.0.0.1:7991"] }, transport: { link: { tx: { lease: 3000 } } } }'
    )
    flag_file.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:7992"] } }')
    monkeypatch.setenv("ZENOH_CONFIG", str(env_file))
    from_env = settings_from_args(build_parser().parse_args(["control"]), role="controller")
    assert from_env.config_path == env_file
    cfg = build_config(from_env)
    # the file's endpoint, not the lone controller's default tcp/127.0.0.1:7447; the file's lease, not ours
    assert _get(cfg, "listen/endpoints") == ["tcp/127.0.0.1:7991"] and _get(cfg, "transport/link/tx/lease") == 3000
    flagged = settings_from_args(build_parser().parse_args(["control", "--zenoh-config", str(flag_file)]))
    assert flagged.config_path == flag_file  # the option wins over the environment
    monkeypatch.setenv("ZENOH_CONFIG", "")
    assert settings_from_args(build_parser().parse_args(["control"]), role="controller").listen == (
        "tcp/127.0.0.1:7447",
    )  # empty: as if unset
    monkeypatch.setenv("ZENOH_CONFIG", str(tmp_path / "missing.json5"))
    with pytest.raises(BridgeError, match=r"\$ZENOH_CONFIG names .*missing.json5, which is not a file"):
        settings_from_args(build_parser().parse_args(["control"]), role="controller")

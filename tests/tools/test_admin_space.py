"""Monitoring without our tools: ``lrognav up``'s router opens Zenoh's admin space read-only on
loopback, so a plain Zenoh session sees the services' sessions, subscribers and tokens."""

from __future__ import annotations

import json
import signal

from lrognav.transport.router import is_loopback, router_config
from tests.bus.helpers import ROOT, wait_for
from tests.tools.test_up import _plain_client, _start_up


def _admin(session, selector: str = "@/**") -> dict[str, bytes]:
    return {
        str(r.ok.key_expr): r.ok.payload.to_bytes()
        for r in session.get(selector, timeout=2.0)
        if r.ok
    }


def test_a_plain_zenoh_session_sees_the_services_in_the_admin_space(port, tmp_path):
    proc, out = _start_up(port, tmp_path)
    try:
        out.wait_for("admin space @/** readable", timeout_s=30)
        out.wait_for("started recorder")
        with _plain_client(port) as plain:
            seen: dict[str, bytes] = {}

            def recorder_visible() -> bool:
                seen.clear()
                seen.update(_admin(plain))
                return any(k.endswith("/lrognav/robot0/alive/recorder") for k in seen) and any(
                    k.endswith("/subscriber/lrognav/robot0/**") for k in seen
                )

            wait_for(recorder_visible, timeout_s=30, what=f"the recorder in @/**: {sorted(seen)}")
            (router_key,) = [k for k in seen if k.count("/") == 2 and k.endswith("/router")]
            info = json.loads(seen[router_key])
            assert len(info["sessions"]) >= 2  # the recorder's and ours
            # Read-only: a put into the admin space changes nothing the router answers.
            zid = router_key.split("/")[1]
            plain.put(f"@/{zid}/router/config/adminspace/enabled", "false")
            assert router_key in _admin(plain, f"@/{zid}/router")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)


def test_the_admin_space_opens_on_loopback_only():
    assert router_config(("tcp/127.0.0.1:7447",)).admin_space
    assert router_config(("tcp/[::1]:7447", "tcp/localhost:7448")).admin_space
    assert router_config().admin_space  # the default endpoint is loopback
    assert not router_config(("tcp/0.0.0.0:7447",)).admin_space
    assert not router_config(("tcp/127.0.0.1:7447", "tcp/192.168.1.5:7447")).admin_space
    assert not is_loopback("tcp/robot.local:7447")  # a name may resolve anywhere
    # A config file decides for itself (router.json5 opens it, on every interface).
    assert not router_config(config_file=ROOT / "deploy" / "zenoh" / "router.json5").admin_space
    # The children's own configs never carry it.
    from lrognav.config import BusConfig

    assert "admin" not in json.dumps(BusConfig().to_env()).lower()

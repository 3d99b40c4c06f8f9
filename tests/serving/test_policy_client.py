"""``PolicyClient`` against a keyed server (the deploy app served by uvicorn in a thread, on loopback): API keys,
401s, retries with backoff on connection errors only, the server's JSON errors, and a light import."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import json_numpy
import numpy as np
import pytest
import requests
import uvicorn
from repo_scripts import free_port
from tiny_models import random_image

from prismatic.serving import PolicyClient, PolicyServerError, deploy
from prismatic.serving import client as client_module
from prismatic.vla.prompting import vla_prompt

ROOT = Path(__file__).resolve().parents[2]
API_KEY = "test-key-0123456789"
IMAGE = random_image(np.random.default_rng(5), 112)
INSTRUCTION = "stack the blocks"


@pytest.fixture(scope="module")
def keyed_server(tiny_vla_dir) -> str:
    """``deploy.build_app`` with ``--api_key``, served on a free loopback port by uvicorn in a daemon thread."""
    cfg = deploy.parse_config(["--openvla_path", str(tiny_vla_dir), "--api_key", API_KEY, "--max_batch_size", "4"])
    app = deploy.build_app(cfg)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        app.state.policy.close()


@pytest.fixture(scope="module")
def expected(tiny_vla) -> np.ndarray:
    model, processor = tiny_vla
    return model.predict_action(**processor(vla_prompt(INSTRUCTION), IMAGE))


class CountingSession(requests.Session):
    """A session that counts requests and can fail the first ``fail_first`` of them as unreachable."""

    def __init__(self, fail_first: int = 0) -> None:
        super().__init__()
        self.calls, self.fail_first = 0, fail_first

    def request(self, *args, **kwargs):
        self.calls += 1
        if self.calls <= self.fail_first:
            raise requests.exceptions.ConnectionError("simulated: connection refused")
        return super().request(*args, **kwargs)


def test_act_with_api_key(keyed_server, expected):
    with PolicyClient(keyed_server, api_key=API_KEY) as client:
        np.testing.assert_allclose(client.act(IMAGE, INSTRUCTION), expected, rtol=0, atol=1e-12)
        meta = client.metadata()
        assert meta["api_key_required"] is True and meta["action_dim"] == {"tiny_ds": 7}
        assert client.health() == {"status": "ok"}


def test_bearer_token_and_url_with_act_suffix(keyed_server, expected):
    body = json_numpy.dumps({"image": IMAGE, "instruction": INSTRUCTION})
    reply = requests.post(f"{keyed_server}/act", data=body, timeout=30,
                          headers={"Authorization": f"Bearer {API_KEY}", "Content-Type": "application/json"})
    assert reply.status_code == 200, reply.text
    np.testing.assert_allclose(reply.json(), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(PolicyClient(f"{keyed_server}/act/", api_key=API_KEY).act(IMAGE, INSTRUCTION), expected)


@pytest.mark.parametrize("headers", [{}, {"X-API-Key": "wrong"}, {"Authorization": "Bearer wrong"},
                                     {"Authorization": API_KEY}])
def test_keyed_server_refuses_without_the_key(keyed_server, headers):
    body = json_numpy.dumps({"image": IMAGE, "instruction": INSTRUCTION})
    for method, path, data in (("POST", "/act", body), ("GET", "/metadata", None)):
        reply = requests.request(method, f"{keyed_server}{path}", data=data, headers=headers, timeout=30)
        assert reply.status_code == 401
        assert "X-API-Key" in reply.json()["error"]
    assert requests.get(f"{keyed_server}/health", timeout=5).status_code == 200  # liveness stays open


def test_http_errors_raise_with_the_servers_message_and_are_not_retried(keyed_server):
    session = CountingSession()
    client = PolicyClient(keyed_server, session=session, max_retries=3, backoff_s=0.01)
    with pytest.raises(PolicyServerError) as err:
        client.act(IMAGE, INSTRUCTION)
    assert err.value.status == 401 and "X-API-Key" in err.value.error
    assert session.calls == 1
    keyed = PolicyClient(keyed_server, api_key=API_KEY, session=CountingSession(), max_retries=3)
    with pytest.raises(PolicyServerError) as err:
        keyed.act(IMAGE, INSTRUCTION, unnorm_key="nope")
    assert err.value.status == 422 and "['tiny_ds']" in err.value.error
    assert keyed.session.calls == 1


def test_connection_errors_are_retried_with_exponential_backoff(keyed_server, expected, monkeypatch):
    sleeps: list[float] = []
    monkeypatch.setattr(client_module.time, "sleep", sleeps.append)
    session = CountingSession(fail_first=2)
    client = PolicyClient(keyed_server, api_key=API_KEY, session=session, max_retries=3, backoff_s=0.1)
    np.testing.assert_allclose(client.act(IMAGE, INSTRUCTION), expected, rtol=0, atol=1e-12)
    assert session.calls == 3 and sleeps == pytest.approx([0.1, 0.2])


def test_unreachable_server_raises_after_the_retries(monkeypatch):
    sleeps: list[float] = []
    monkeypatch.setattr(client_module.time, "sleep", sleeps.append)
    session = CountingSession()
    client = PolicyClient(f"http://127.0.0.1:{free_port()}", session=session, timeout=2, max_retries=4,
                          backoff_s=0.5, max_backoff_s=2.0)
    with pytest.raises(requests.exceptions.ConnectionError):
        client.health()
    assert session.calls == 5 and sleeps == pytest.approx([0.5, 1.0, 2.0, 2.0])


def test_client_checks_the_image_before_sending():
    session = CountingSession()
    client = PolicyClient("http://127.0.0.1:9", session=session)
    for bad in (IMAGE.astype(np.float32), IMAGE[..., 0], IMAGE[..., :2]):
        with pytest.raises(ValueError, match="uint8 H x W x 3"):
            client.act(bad, INSTRUCTION)
    assert session.calls == 0


def test_client_reads_a_released_style_reply(monkeypatch):
    """The released server answers with a json_numpy-encoded array; the client decodes that too."""
    action = np.linspace(-1, 1, 7)

    class FakeSession(requests.Session):
        def request(self, *args, **kwargs):
            response = requests.Response()
            response.status_code, response._content = 200, json_numpy.dumps(action).encode()
            return response

    np.testing.assert_allclose(PolicyClient("http://127.0.0.1:9", session=FakeSession()).act(IMAGE, "x"), action)


def test_client_module_needs_only_requests_json_numpy_numpy():
    """client.py on its own (as copied to a robot computer) imports no torch, FastAPI or TensorFlow."""
    path = str(ROOT / "prismatic" / "serving" / "client.py")
    code = (
        "import importlib.util, sys\n"
        f"spec = importlib.util.spec_from_file_location('policy_client', {path!r})\n"
        "mod = importlib.util.module_from_spec(spec); spec.loader.exec_module(mod)\n"
        "heavy = [m for m in ('torch', 'fastapi', 'uvicorn', 'tensorflow', 'transformers') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "assert mod.PolicyClient('http://127.0.0.1:9').url == 'http://127.0.0.1:9'\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr

"""The policy server as a robot sees it: ``vla_scripts/deploy.py`` in a subprocess on a loopback port, driven by the
released-style client (``json_numpy.patch(); requests.post(url, json=payload)``) and by ``PolicyClient``; plus the
thread-safe ``Policy`` it wraps, in-process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import json_numpy
import numpy as np
import pytest
import requests
from repo_scripts import free_port
from tiny_models import make_tiny_vla, random_image, tiny_norm_stats

from prismatic.vla.prompting import vla_prompt
from prismatic.serving import PolicyClient
from prismatic.serving.app import parse_act_request, ApiError
from prismatic.serving.policy import Policy, check_image
from prismatic.vla.image_ops import center_crop

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "vla_scripts" / "deploy.py"
MAX_BODY = 1_000_000
MAX_SIDE = 400
STARTUP_TIMEOUT_S = 120.0
REQUEST_TIMEOUT_S = 30.0


def wait_for_health(url: str, proc: subprocess.Popen | None, log: Path | None, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}:\n{log.read_text() if log else ''}")
        try:
            if requests.get(f"{url}/health", timeout=2).status_code == 200:
                return
        except requests.exceptions.ConnectionError:
            pass
        time.sleep(0.25)
    raise TimeoutError(f"server not healthy after {timeout_s} s:\n{log.read_text() if log else ''}")


@pytest.fixture(scope="module")
def server(tiny_vla_dir, tmp_path_factory, request) -> str:
    """``deploy.py`` on a free loopback port, started once for the module and killed afterwards."""
    port = free_port()
    log = tmp_path_factory.mktemp("server") / "deploy.log"
    env = {k: v for k, v in os.environ.items() if k != "OPENVLA_API_KEY"}
    cmd = [sys.executable, str(DEPLOY), "--openvla_path", str(tiny_vla_dir), "--port", str(port),
           "--max_body_bytes", str(MAX_BODY), "--max_image_side", str(MAX_SIDE), "--log_level", "warning",
           # One intra-op thread: on a small shared CI box, OpenMP threads spinning against the test process (and
           # any other jobs) make each batch ~10x slower; correctness does not depend on it.
           "--threads", "1"]
    with open(log, "wb") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    url = f"http://127.0.0.1:{port}"
    try:
        request.getfixturevalue("expected")  # computed in-process while the server starts
        wait_for_health(url, proc, log, STARTUP_TIMEOUT_S)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@pytest.fixture
def released_json():
    """``json_numpy.patch()`` as a released-style client calls it, undone afterwards (it patches ``json``)."""
    saved = (json.dumps, json.loads, json.dump, json.load)
    json_numpy.patch()
    yield
    json.dumps, json.loads, json.dump, json.load = saved


def expected_action(tiny_vla, image: np.ndarray, instruction: str) -> np.ndarray:
    model, processor = tiny_vla
    return model.predict_action(**processor(vla_prompt(instruction), image))


IMAGES = [random_image(np.random.default_rng(seed), size) for seed, size in ((1, 128), (2, 96), (3, 160), (4, 64))]
INSTRUCTIONS = ["pick up the cup", "Open the DRAWER", "push the red block left", "wipe the table"]


@pytest.fixture(scope="module")
def expected(tiny_vla) -> list[np.ndarray]:
    return [expected_action(tiny_vla, img, text) for img, text in zip(IMAGES, INSTRUCTIONS)]


def good_request(url: str) -> None:
    """The request that must still succeed after each bad one."""
    reply = requests.post(f"{url}/act", data=json_numpy.dumps({"image": IMAGES[0], "instruction": INSTRUCTIONS[0]}),
                          headers={"Content-Type": "application/json"}, timeout=REQUEST_TIMEOUT_S)
    assert reply.status_code == 200, reply.text
    assert len(reply.json()) == 7


# === Over HTTP ===
def test_health_and_metadata(server):
    assert requests.get(f"{server}/health", timeout=5).json() == {"status": "ok"}
    meta = PolicyClient(server).metadata()
    assert meta["unnorm_keys"] == ["tiny_ds"]
    assert meta["action_dim"] == {"tiny_ds": 7}
    assert meta["precision"] == "fp32"
    assert meta["api_key_required"] is False
    assert meta["max_body_bytes"] == MAX_BODY and meta["max_image_side"] == MAX_SIDE
    assert Path(meta["model"]).name == "tiny-openvla"


def test_released_style_client(server, expected, released_json):
    """Exactly what a client written for the released server does; the reply is a JSON list of floats."""
    for image, instruction, want in zip(IMAGES[:2], INSTRUCTIONS[:2], expected[:2]):
        payload = {"image": image, "instruction": instruction, "unnorm_key": "tiny_ds"}
        action = requests.post(f"{server}/act", json=payload, timeout=REQUEST_TIMEOUT_S).json()
        assert isinstance(action, list) and all(isinstance(v, float) for v in action)
        np.testing.assert_allclose(np.asarray(action), want, rtol=0, atol=1e-12)
    # The release's double-encoded form ({"encoded": <JSON string>}) works too.
    encoded = {"encoded": json.dumps({"image": IMAGES[1], "instruction": INSTRUCTIONS[1]})}
    action = requests.post(f"{server}/act", json=encoded, timeout=REQUEST_TIMEOUT_S).json()
    np.testing.assert_allclose(np.asarray(action), expected[1], rtol=0, atol=1e-12)


def test_policy_client_matches_in_process(server, expected):
    with PolicyClient(server, timeout=REQUEST_TIMEOUT_S) as client:
        for image, instruction, want in zip(IMAGES[2:], INSTRUCTIONS[2:], expected[2:]):
            action = client.act(image, instruction)
            assert action.shape == (7,) and action.dtype == np.float64
            np.testing.assert_allclose(action, want, rtol=0, atol=1e-12)
        np.testing.assert_allclose(client.act(IMAGES[0], INSTRUCTIONS[0], unnorm_key="tiny_ds"), expected[0])


def _payload(**fields) -> bytes:
    return json_numpy.dumps(fields).encode()


IMG = random_image(np.random.default_rng(9), 32)
BAD_REQUESTS = {
    "malformed JSON": (b'{"image": [1, 2', 400, "malformed JSON"),
    "not an object": (b"[1, 2, 3]", 400, "must be a JSON object"),
    "empty body": (b"", 400, "empty request body"),
    "undecodable array": (b'{"image": {"__numpy__": "AAAA", "dtype": "<f8", "shape": [5, 5]}, "instruction": "x"}',
                          400, "could not be decoded"),
    "missing image": (_payload(instruction="pick"), 422, "missing field(s) ['image']"),
    "missing instruction": (_payload(image=IMG), 422, "missing field(s) ['instruction']"),
    "image as a list": (json.dumps({"image": IMG.tolist(), "instruction": "x"}).encode(), 422, "json_numpy"),
    "float image": (_payload(image=IMG.astype(np.float32), instruction="x"), 422, "dtype uint8"),
    "rank 2 image": (_payload(image=IMG[..., 0].copy(), instruction="x"), 422, "rank 3"),
    "rank 4 image": (_payload(image=IMG[None], instruction="x"), 422, "rank 3"),
    "RGBA image": (_payload(image=np.zeros((8, 8, 4), np.uint8), instruction="x"), 422, "3 channels"),
    "empty image": (_payload(image=np.zeros((0, 8, 3), np.uint8), instruction="x"), 422, "empty"),
    "oversized image": (_payload(image=np.zeros((MAX_SIDE + 1, 8, 3), np.uint8), instruction="x"), 413,
                        f"limit of {MAX_SIDE} pixels"),
    "body over the limit": (_payload(image=np.zeros((300, 300, 3), np.uint8), instruction="x", pad="y" * MAX_BODY),
                            413, f"limit of {MAX_BODY} bytes"),
    "non-string instruction": (_payload(image=IMG, instruction=42), 422, "'instruction' must be a string"),
    "null instruction": (_payload(image=IMG, instruction=None), 422, "'instruction' must be a string"),
    "empty instruction": (_payload(image=IMG, instruction="  "), 422, "'instruction' is empty"),
    "unknown unnorm_key": (_payload(image=IMG, instruction="x", unnorm_key="bridge_orig"), 422, "['tiny_ds']"),
    "non-string unnorm_key": (_payload(image=IMG, instruction="x", unnorm_key=3), 422, "'unnorm_key' must be"),
}


@pytest.mark.parametrize("case", list(BAD_REQUESTS))
def test_bad_request_gets_4xx_and_server_keeps_serving(server, case):
    body, status, fragment = BAD_REQUESTS[case]
    reply = requests.post(f"{server}/act", data=body, headers={"Content-Type": "application/json"},
                          timeout=REQUEST_TIMEOUT_S)
    assert reply.status_code == status, reply.text
    error = reply.json()["error"]
    assert fragment in error, error
    good_request(server)


def test_unknown_route_and_method_get_json_errors(server):
    for method, path, status in (("GET", "/nope", 404), ("GET", "/act", 405), ("DELETE", "/health", 405)):
        reply = requests.request(method, f"{server}{path}", timeout=5)
        assert reply.status_code == status and "POST /act" in reply.json()["error"]


def test_concurrent_requests(server, expected):
    """8 threads x 25 requests, each answered correctly (the server micro-batches them)."""
    n_threads, n_requests = 8, 25
    deadline = time.monotonic() + 240.0

    def worker(thread_id: int) -> list[tuple[int, np.ndarray]]:
        results = []
        with PolicyClient(server, timeout=REQUEST_TIMEOUT_S) as client:
            for i in range(n_requests):
                assert time.monotonic() < deadline, "concurrency test ran out of time"
                k = (thread_id + i) % len(IMAGES)
                results.append((k, client.act(IMAGES[k], INSTRUCTIONS[k])))
        return results

    with ThreadPoolExecutor(n_threads) as pool:
        per_thread = list(pool.map(worker, range(n_threads)))
    assert sum(len(r) for r in per_thread) == n_threads * n_requests
    for results in per_thread:
        for k, action in results:
            np.testing.assert_allclose(action, expected[k], rtol=0, atol=1e-9)
    good_request(server)


# === In-process: the Policy and request parsing ===
def test_policy_threads_match_single_calls(tiny_vla, expected):
    model, processor = tiny_vla
    policy = Policy(model, processor, max_batch_size=4)
    try:
        barrier = threading.Barrier(4)

        def call(k: int) -> np.ndarray:
            barrier.wait(timeout=30)
            return policy.act(IMAGES[k], INSTRUCTIONS[k], timeout=60)

        with ThreadPoolExecutor(4) as pool:
            actions = list(pool.map(call, range(4)))
        for action, want in zip(actions, expected):
            np.testing.assert_allclose(action, want, rtol=0, atol=1e-9)
        batch = policy.predict(IMAGES, INSTRUCTIONS)
        np.testing.assert_allclose(batch, np.stack(expected), rtol=0, atol=1e-9)
    finally:
        policy.close()


def test_policy_center_crop(tiny_vla):
    model, processor = tiny_vla
    policy = Policy(model, processor, center_crop=True)
    try:
        image = IMAGES[2]
        want = expected_action(tiny_vla, center_crop(image, 0.9), INSTRUCTIONS[2])
        np.testing.assert_allclose(policy.act(image, INSTRUCTIONS[2], timeout=60), want, rtol=0, atol=1e-12)
        assert policy.metadata()["center_crop"] is True
    finally:
        policy.close()


def test_policy_with_several_datasets_needs_unnorm_key():
    stats = {**tiny_norm_stats(7, "ds_a"), **tiny_norm_stats(5, "ds_b")}
    model, processor = make_tiny_vla(norm_stats=stats)
    policy = Policy(model, processor)
    try:
        assert policy.action_dims == {"ds_a": 7, "ds_b": 5}
        with pytest.raises(ValueError, match=r"\['ds_a', 'ds_b'\]"):
            policy.act(IMAGES[0], "pick", timeout=60)
        body = json_numpy.dumps({"image": IMAGES[0], "instruction": "pick"}).encode()
        with pytest.raises(ApiError) as err:
            parse_act_request(body, policy, MAX_SIDE, 1000)
        assert err.value.status == 422 and "ds_a" in err.value.message
        assert policy.act(IMAGES[0], "pick", unnorm_key="ds_b", timeout=60).shape == (5,)
    finally:
        policy.close()


def test_check_image_names_the_fix():
    with pytest.raises(ValueError, match="astype"):
        check_image(np.zeros((4, 4, 3), np.float64))
    with pytest.raises(ValueError, match="json_numpy"):
        check_image([[0, 0, 0]])
    with pytest.raises(ValueError, match="limit of 16"):
        check_image(np.zeros((17, 4, 3), np.uint8), max_side=16)
    assert check_image(IMG) is IMG

"""The HTTP API in-process (FastAPI's TestClient): validation, limits, auth, states, results.

No worker runs here: jobs stay queued, their first message waits in the embedded
(filesystem) broker under the test's data directory.
"""

from __future__ import annotations

import io
import json
import stat
import zipfile
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api.main import create_app
from core import flow, transitions
from core.config import Settings
from core.db import FINAL_STATES, Job, JobState, session_scope, utcnow
from tests.service.conftest import (
    KEY_A,
    KEY_ADMIN,
    KEY_B,
    KEYS,
    Database,
    auth,
    horizon_net_bytes,
    jpeg_bytes,
    make_tour,
    png_bytes,
    tour_files,
)


@pytest.fixture
def settings(tmp_path: Path, database: Database) -> Settings:
    return Settings(
        data_dir=tmp_path / "data",
        database_url=database.url,
        api_keys=KEYS,
    )


def client_for(settings: Settings, **changes) -> TestClient:
    return TestClient(create_app(settings.model_copy(update=changes)))


@pytest.fixture
def client(settings: Settings) -> TestClient:
    with TestClient(create_app(settings)) as test_client:
        yield test_client


def leftovers(settings: Settings) -> list[Path]:
    """Files an upload left behind (staging or job folders)."""
    found = []
    for folder in (settings.staging_dir, settings.jobs_dir):
        if folder.exists():
            found += [p for p in folder.rglob("*") if p.is_file()]
    return found


def create(client: TestClient, tour: Path, options: dict | None = None, key: str = KEY_A, **data):
    form = {"options": json.dumps(options or {}), **data}
    return client.post("/v1/jobs", files=tour_files(tour), data=form, headers=auth(key))


def assert_error(answer, status: int, code: str, words: str = "") -> dict:
    assert answer.status_code == status, answer.text
    error = answer.json()["error"]
    assert error["code"] == code, error
    assert words.lower() in error["message"].lower(), error
    return error


# --- options ---------------------------------------------------------------------------


def test_options_come_from_the_pipeline_model(client: TestClient) -> None:
    from pipeline.options import ReconstructOptions

    answer = client.get("/v1/options")
    assert answer.status_code == 200
    options = {o["name"]: o for o in answer.json()["options"]}
    assert set(options) == set(ReconstructOptions.model_fields)
    assert options["threshold"]["minimum"] == 0.0 and options["threshold"]["maximum"] == 1.0
    assert options["threshold"]["type"] == "number" and options["threshold"]["nullable"]
    assert options["layouts"]["enum"] == ["auto", "gt", "horizon_net", "model"]
    assert options["layouts"]["default"] == "auto"
    assert options["camera_height_m"]["flag"] == "--camera-height-m"
    assert all(o["help"] for o in options.values())


def test_bad_options_are_refused_naming_the_field(
    client: TestClient, settings: Settings, tour: Path
) -> None:
    error = assert_error(
        create(client, tour, {"threshold": 2}), 422, "invalid_options", "threshold"
    )
    assert error["details"][0]["field"] == "options.threshold"
    # The model option names one of the server's models, never a path on the server.
    error = assert_error(create(client, tour, {"model": "/etc/passwd"}), 422, "invalid_options")
    assert error["details"][0]["field"] == "options.model"
    error = assert_error(create(client, tour, {"bogus": 1}), 422, "invalid_options", "bogus")
    assert error["details"][0]["field"] == "options.bogus"
    answer = client.post(
        "/v1/jobs", json={"upload": "incremental", "options": {"layouts": "magic"}}, headers=auth()
    )
    assert_error(answer, 422, "invalid_options", "options.layouts")
    assert leftovers(settings) == []
    assert client.get("/v1/jobs", headers=auth()).json()["jobs"] == []


# --- auth ------------------------------------------------------------------------------


def test_keys_are_required_and_jobs_are_private(client: TestClient, tour: Path) -> None:
    answer = client.get("/v1/jobs")
    assert_error(answer, 401, "unauthorized", "missing API key")
    assert answer.headers["www-authenticate"] == "Bearer"
    assert_error(
        client.get("/v1/jobs", headers=auth("wrong-key-xxxxxxxxxxxx")),
        401,
        "unauthorized",
        "unknown",
    )
    job = create(client, tour).json()
    assert_error(client.get(f"/v1/jobs/{job['id']}", headers=auth(KEY_B)), 404, "not_found")
    assert_error(client.post(f"/v1/jobs/{job['id']}/cancel", headers=auth(KEY_B)), 404, "not_found")
    assert_error(client.delete(f"/v1/jobs/{job['id']}", headers=auth(KEY_B)), 404, "not_found")
    assert client.get("/v1/jobs", headers=auth(KEY_B)).json()["jobs"] == []
    assert_error(client.get("/v1/jobs?all=true", headers=auth(KEY_B)), 403, "forbidden")
    everyone = client.get("/v1/jobs?all=true", headers=auth(KEY_ADMIN)).json()["jobs"]
    assert [j["id"] for j in everyone] == [job["id"]]


def test_keys_are_held_hashed(settings: Settings) -> None:
    app = create_app(settings)
    held = repr(vars(app.state.keys))
    assert KEY_A not in held and KEY_B not in held
    assert app.state.keys.lookup(KEY_A).name == "alice"


def test_unsafe_settings_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="VISIBILITY_TIMEOUT"):
        Settings(
            stage_hard_time_limit_s=3600, stage_soft_time_limit_s=3000, visibility_timeout_s=3600
        )
    with pytest.raises(ValueError, match="SOFT_TIME_LIMIT"):
        Settings(stage_hard_time_limit_s=100, stage_soft_time_limit_s=100)
    with pytest.raises(ValueError, match="no API keys"):
        create_app(Settings(data_dir=tmp_path, api_keys=None, api_keys_file=None))
    keys_file = tmp_path / "keys"
    keys_file.write_text("# team\ncarol:carol-key-0123456789abcd\n")
    app = create_app(Settings(data_dir=tmp_path, api_keys_file=keys_file))
    assert app.state.keys.lookup("carol-key-0123456789abcd").name == "carol"
    keys_file.write_text("carol:short\n")
    with pytest.raises(ValueError, match="shorter than 16"):
        create_app(Settings(data_dir=tmp_path, api_keys_file=keys_file))


# --- one-shot upload -------------------------------------------------------------------


def test_one_shot_upload_queues_the_job(settings: Settings, tour: Path) -> None:
    client = client_for(settings, webhook_allow_private=True)
    answer = create(client, tour, {"threshold": 0.5}, webhook="http://127.0.0.1:9/hook")
    assert answer.status_code == 202, answer.text
    job = answer.json()
    assert answer.headers["location"] == f"/v1/jobs/{job['id']}"
    assert job["state"] == "queued" and job["options"] == {"threshold": 0.5}
    assert job["retention_seconds"] == settings.retention_s
    assert job["webhook"]["url"] == "http://127.0.0.1:9/hook"
    stored = flow.job_paths(settings, job["id"]).tour
    assert sorted(p.name for p in (stored / "panos").iterdir()) == sorted(
        p.name for p in (tour / "panos").iterdir()
    )
    assert (stored / "zind_data.json").read_bytes() == (tour / "zind_data.json").read_bytes()
    assert flow.queue_depth(settings) == 1  # the layout stage's message
    assert list(settings.staging_dir.iterdir()) == []


@pytest.mark.parametrize(
    ("url", "words"),
    [
        ("http://127.0.0.1:9/hook", "loopback"),
        ("http://localhost/hook", "loopback"),
        ("http://169.254.169.254/latest/meta-data", "link-local"),
        ("http://10.1.2.3/hook", "private"),
        ("http://[::1]/hook", "loopback"),
        ("https://user:secret@example.com/hook", "credentials"),
        ("ftp://example.com/hook", "http"),
        ("http://no-such-host.invalid/hook", "does not resolve"),
    ],
)
def test_webhooks_go_to_public_addresses_only(
    client: TestClient, settings: Settings, tour: Path, url: str, words: str
) -> None:
    answer = create(client, tour, webhook=url)
    error = assert_error(answer, 422, "invalid_webhook", words)
    assert error["details"][0]["field"] == "webhook"
    assert leftovers(settings) == []


def test_a_per_key_quota_of_active_jobs(settings: Settings, tour: Path) -> None:
    client = client_for(settings, max_active_jobs_per_key=2)
    first = create(client, tour, id="quota-1")
    assert first.status_code == 202
    assert (
        client.post("/v1/jobs", json={"upload": "incremental"}, headers=auth()).status_code == 201
    )
    error = assert_error(create(client, tour), 429, "quota_exceeded", "MAX_ACTIVE_JOBS_PER_KEY")
    assert error["details"] == {"active": 2, "limit": 2}
    # a retry of a job it has is answered, and another key has its own quota
    assert create(client, tour, id="quota-1").status_code == 200
    assert create(client, tour, key=KEY_B).status_code == 202
    # once a job ends, there is room again
    client.post(f"/v1/jobs/{first.json()['id']}/cancel", headers=auth())
    assert create(client, tour).status_code == 202
    assert list(settings.staging_dir.glob("*")) == []  # the refused upload left nothing


def test_client_chosen_id_makes_a_retried_create_safe(client: TestClient, tour: Path) -> None:
    first = create(client, tour, id="house-7")
    assert first.status_code == 202 and first.json()["id"] == "house-7"
    again = create(client, tour, id="house-7")
    assert again.status_code == 200 and again.json()["created_at"] == first.json()["created_at"]
    assert_error(create(client, tour, key=KEY_B, id="house-7"), 409, "id_taken")
    assert_error(create(client, tour, id="../etc"), 422, "invalid_id")


def test_zip_upload(client: TestClient, settings: Settings, tour: Path) -> None:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for path in sorted(tour.rglob("*")):
            if path.is_file():
                archive.write(path, f"my_tour/{path.relative_to(tour)}")
        archive.writestr("my_tour/README.txt", "ignored")
    answer = client.post(
        "/v1/jobs", files={"tour": ("t.zip", buffer.getvalue(), "application/zip")}, headers=auth()
    )
    assert answer.status_code == 202, answer.text
    stored = flow.job_paths(settings, answer.json()["id"]).tour
    assert len(list((stored / "panos").iterdir())) == 4
    assert (stored / "zind_data.json").is_file() and not (stored / "README.txt").exists()


def _zip(entries: list[tuple[str, bytes]], link: str | None = None) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, data in entries:
            archive.writestr(name, data)
        if link:
            info = zipfile.ZipInfo(link)
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            archive.writestr(info, "/etc/passwd")
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("entries", "link", "status", "code", "words"),
    [
        ([("../evil.jpg", b"x")], None, 422, "unsafe_zip", "escapes"),
        ([("/abs/panos/a.jpg", b"x")], None, 422, "unsafe_zip", "escapes"),
        ([("panos/a/../../../b.jpg", b"x")], None, 422, "unsafe_zip", "escapes"),
        ([("zind_data.json", b"{}")], "panos/link.jpg", 422, "unsafe_zip", "link"),
        ([("panos/a.jpg", b"not an image")], None, 415, "unsupported_media_type", "neither JPEG"),
        ([(f"panos/p{i}.jpg", b"x") for i in range(12)], None, 413, "zip_too_many_entries", ""),
        ([("panos/big.jpg", b"\0" * 20000)], None, 413, "zip_too_large", "PANOPLAN_MAX_ZIP"),
        ([("panos/big.jpg", b"\0" * 6000)], None, 413, "image_too_large", "MAX_IMAGE_BYTES"),
    ],
)
def test_unsafe_or_oversized_zips_are_refused(
    settings: Settings, entries, link, status, code, words
) -> None:
    client = client_for(
        settings, max_zip_entries=10, max_zip_uncompressed_bytes=10000, max_image_bytes=5000
    )
    data = _zip(entries, link)
    answer = client.post(
        "/v1/jobs", files={"tour": ("t.zip", data, "application/zip")}, headers=auth()
    )
    assert_error(answer, status, code, words)
    assert leftovers(settings) == []
    assert not (Path(settings.data_dir).parent / "evil.jpg").exists()


def _patched_zip(flag_bits: int = 0, method: int | None = None, corrupt: bool = False) -> bytes:
    """A one-pano zip whose headers say encrypted / an unknown method, or whose data is bad."""
    data = bytearray(_zip([("panos/a.jpg", jpeg_bytes(512, 256))]))
    for signature, flags_at, method_at in ((b"PK\x03\x04", 6, 8), (b"PK\x01\x02", 8, 10)):
        at = data.find(signature)
        data[at + flags_at] |= flag_bits
        if method is not None:
            data[at + method_at : at + method_at + 2] = method.to_bytes(2, "little")
    if corrupt:  # one byte of the stored image: its CRC no longer matches
        data[data.find(b"JFIF") + 1] ^= 0xFF
    return bytes(data)


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (_patched_zip(corrupt=True), "damaged"),
        (_patched_zip(flag_bits=1), "encrypted"),
        (_patched_zip(method=99), "compression method"),
    ],
)
def test_damaged_zip_entries_are_refused_naming_them(settings: Settings, data, words) -> None:
    answer = client_for(settings).post(
        "/v1/jobs", files={"tour": ("t.zip", data, "application/zip")}, headers=auth()
    )
    assert_error(answer, 422, "damaged_zip", words)
    assert "panos/a.jpg" in answer.json()["error"]["message"]
    assert leftovers(settings) == []


def test_deeply_nested_json_is_refused_naming_the_field(settings: Settings) -> None:
    client = client_for(settings)
    photo = ("panos", ("a.jpg", jpeg_bytes(512, 256), "image/jpeg"))
    nested = "[" * 100_000 + "]" * 100_000
    answer = client.post("/v1/jobs", files=[photo], data={"options": nested}, headers=auth())
    assert_error(answer, 422, "invalid_options", "nested too deeply")
    layout = ("layouts", ("zind_data.json", nested.encode(), "application/json"))
    answer = client.post("/v1/jobs", files=[photo, layout], headers=auth())
    assert_error(answer, 422, "invalid_layout", "zind_data.json")
    assert leftovers(settings) == []


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_nan_or_inf_in_a_layout_is_refused_at_upload(
    settings: Settings, tmp_path: Path, value: float
) -> None:
    from tests.scenes import two_room_scene, write_tour

    tour = write_tour(tmp_path / "scene", *two_room_scene())
    zind = json.loads((tour / "zind_data.json").read_text())
    floor = next(iter(zind["merger"].values()))
    record = next(iter(next(iter(next(iter(floor.values())).values())).values()))
    record["layout_raw"]["vertices"][2][1] = value
    (tour / "zind_data.json").write_text(json.dumps(zind))
    client = client_for(settings)
    answer = client.post("/v1/jobs", files=tour_files(tour), headers=auth())
    error = assert_error(answer, 422, "invalid_layout", "zind_data.json")
    assert "finite" in error["message"] and str(tmp_path) not in error["message"]
    assert leftovers(settings) == []
    # the same in an incremental upload, and in a HorizonNet file
    job = client.post("/v1/jobs", json={"upload": "incremental"}, headers=auth()).json()
    put = client.put(
        f"/v1/jobs/{job['id']}/layouts/zind_data.json",
        content=(tour / "zind_data.json").read_bytes(),
        headers=auth(),
    )
    assert_error(put, 422, "invalid_layout", "every number must be finite")
    hn = json.loads(horizon_net_bytes())
    hn["predictions"]["room_shape"]["raw_predictions"]["floor_boundary"][7] = value
    put = client.put(
        f"/v1/jobs/{job['id']}/layouts/a.json", content=json.dumps(hn).encode(), headers=auth()
    )
    assert_error(put, 422, "invalid_layout", "a.json: predictions.room_shape.raw_predictions")
    # anywhere in the file, a field that no reader uses included
    hn = json.loads(horizon_net_bytes())
    hn["predictions"]["room_shape"]["corners_in_uv"] = [[0.1, value]]
    put = client.put(
        f"/v1/jobs/{job['id']}/layouts/a.json", content=json.dumps(hn).encode(), headers=auth()
    )
    assert_error(put, 422, "invalid_layout", "a.json: predictions.room_shape.corners_in_uv[0][1]")
    tour_dir = flow.job_paths(settings, job["id"]).tour
    assert not [p for p in tour_dir.rglob("*") if p.is_file()]


def test_refused_one_shot_uploads_leave_nothing(settings: Settings, tmp_path: Path) -> None:
    tour = make_tour(tmp_path / "t", n=3)
    small = jpeg_bytes()

    def post(client: TestClient, files, options=None):
        return client.post(
            "/v1/jobs", files=files, data={"options": json.dumps(options or {})}, headers=auth()
        )

    zind = ("layouts", ("zind_data.json", b'{"merger": {}}', "application/json"))
    cases = [
        (
            client_for(settings, max_panos=2),
            tour_files(tour),
            413,
            "too_many_panos",
            "PANOPLAN_MAX_PANOS",
        ),
        (
            client_for(settings, max_image_bytes=1000),
            tour_files(tour),
            413,
            "image_too_large",
            "BYTES",
        ),
        (
            client_for(settings, max_image_pixels=1000),
            tour_files(tour),
            413,
            "image_too_large",
            "PIXELS",
        ),
        (
            client_for(settings, max_upload_bytes=2000),
            tour_files(tour),
            413,
            "upload_too_large",
            "PANOPLAN_MAX_UPLOAD_BYTES",
        ),
        (
            client_for(settings),
            [("panos", ("a.jpg", b"GIF89a....", "image/jpeg")), zind],
            415,
            "unsupported_media_type",
            "neither JPEG nor PNG",
        ),
        (
            client_for(settings),
            [("panos", ("a.png", small, "image/png")), zind],
            415,
            "unsupported_media_type",
            "rename",
        ),
        (
            client_for(settings),
            [("panos", ("a.jpg", small[: len(small) // 3], "image/jpeg")), zind],
            422,
            "undecodable_image",
            "damaged",
        ),
        (
            client_for(settings),
            [
                ("panos", ("a.jpg", small, "image/jpeg")),
                ("panos", ("a.png", png_bytes(), "image/png")),
                zind,
            ],
            422,
            "duplicate_pano",
            "a.jpg",
        ),
        (
            client_for(settings),
            [
                ("panos", ("a.jpg", small, "image/jpeg")),
                ("layouts", ("zind_data.json", b"{nope", "application/json")),
            ],
            415,
            "unsupported_media_type",
            "not valid JSON",
        ),
        (client_for(settings), [("panos", ("../a.jpg", small, "image/jpeg")), zind], 202, None, ""),
        (
            client_for(settings),
            [("panos", (".hidden.jpg", small, "image/jpeg")), zind],
            422,
            "invalid_filename",
            "not allowed",
        ),
    ]
    for client, files, status, code, words in cases:
        answer = post(client, files)
        if status == 202:
            # A path in the filename is reduced to its last part, never followed.
            assert answer.status_code == 202, answer.text
            stored = flow.job_paths(settings, answer.json()["id"]).tour
            assert (stored / "panos" / "a.jpg").is_file()
            client.delete(f"/v1/jobs/{answer.json()['id']}", headers=auth())
        else:
            assert_error(answer, status, code, words)
        assert leftovers(settings) == [], (code, leftovers(settings))
    # More parts than any job may have: refused while parsing, before any file is kept.
    many = [("panos", (f"p{i}.jpg", small, "image/jpeg")) for i in range(6)]
    answer = post(client_for(settings, max_panos=2, max_layouts=1), many)
    assert_error(answer, 413, "too_many_panos", "PANOPLAN_MAX_PANOS")
    assert leftovers(settings) == []
    answer = post(client_for(settings), tour_files(tour), {"layouts": "horizon_net"})
    assert_error(answer, 422, "missing_layouts", "pano_00.jpg")
    photos = [("panos", ("a.jpg", small, "image/jpeg"))]
    answer = post(client_for(settings), photos, {"layouts": "gt"})
    assert_error(answer, 422, "missing_layouts", "zind_data.json")
    assert leftovers(settings) == []
    # photos alone, with the default layouts ("auto"): the layout model will read them
    answer = post(client_for(settings), photos)
    assert answer.status_code == 202, answer.text
    client_for(settings).delete(f"/v1/jobs/{answer.json()['id']}", headers=auth())
    answer = client_for(settings).post(
        "/v1/jobs", content=b"x", headers={**auth(), "content-type": "text/plain"}
    )
    assert_error(answer, 415, "unsupported_media_type", "multipart/form-data")


# --- incremental upload ----------------------------------------------------------------


def test_incremental_upload(settings: Settings) -> None:
    client = client_for(settings, max_panos=3)
    answer = client.post(
        "/v1/jobs",
        json={"upload": "incremental", "options": {"seed": 3, "layouts": "gt"}},
        headers=auth(),
    )
    assert answer.status_code == 201, answer.text
    job = answer.json()
    assert job["state"] == "uploading" and job["links"]["commit"].endswith("/commit")
    base = f"/v1/jobs/{job['id']}"
    assert_error(client.post(f"{base}/commit", headers=auth()), 422, "no_panos")
    image = jpeg_bytes()
    import hashlib

    digest = hashlib.sha256(image).hexdigest()
    first = client.put(
        f"{base}/panos/a.jpg", content=image, headers={**auth(), "Content-SHA256": digest}
    )
    assert first.status_code == 201 and first.json()["sha256"] == digest
    again = client.put(f"{base}/panos/a.jpg", content=image, headers=auth())
    assert again.status_code == 200 and again.json()["replaced"] is True
    bad = client.put(
        f"{base}/panos/b.jpg", content=image, headers={**auth(), "Content-SHA256": "0" * 64}
    )
    assert_error(bad, 422, "checksum_mismatch", "send it again")
    assert_error(
        client.put(f"{base}/panos/a.png", content=png_bytes(), headers=auth()),
        409,
        "duplicate_pano",
    )
    assert_error(
        client.put(f"{base}/panos/c.jpg", content=b"\x89PNG\r\n\x1a\nxx", headers=auth()),
        415,
        "unsupported_media_type",
    )
    for name in ("b.jpg", "c.jpg"):
        assert client.put(f"{base}/panos/{name}", content=image, headers=auth()).status_code == 201
    assert_error(
        client.put(f"{base}/panos/d.jpg", content=image, headers=auth()), 413, "too_many_panos"
    )
    assert client.delete(f"{base}/panos/c.jpg", headers=auth()).status_code == 204
    assert_error(client.post(f"{base}/commit", headers=auth()), 422, "missing_layouts")
    layout = client.put(f"{base}/layouts/zind_data.json", content=b'{"merger": {}}', headers=auth())
    assert layout.status_code == 201 and layout.json()["path"] == "zind_data.json"
    assert_error(
        client.put(f"{base}/layouts/a.json", content=b'{"z0": 1}', headers=auth()),
        422,
        "invalid_layout",
        "a.json",
    )
    hn = client.put(f"{base}/layouts/a.json", content=horizon_net_bytes(), headers=auth())
    assert hn.status_code == 201 and hn.json()["path"] == "horizon_net/a.json"
    listing = client.get(f"{base}/panos", headers=auth()).json()
    assert [p["name"] for p in listing["panos"]] == ["a.jpg", "b.jpg"]
    assert listing["panos"][0]["sha256"] == digest
    assert {x["path"] for x in listing["layouts"]} == {"zind_data.json", "horizon_net/a.json"}
    assert_error(
        client.put(f"{base}/panos/a.jpg", content=image, headers=auth(KEY_B)), 404, "not_found"
    )
    committed = client.post(f"{base}/commit", headers=auth())
    assert committed.status_code == 202 and committed.json()["state"] == "queued"
    assert_error(client.post(f"{base}/commit", headers=auth()), 409, "wrong_state", "queued")
    assert_error(
        client.put(f"{base}/panos/e.jpg", content=image, headers=auth()), 409, "wrong_state"
    )
    tour = flow.job_paths(settings, job["id"]).tour
    assert not [p for p in tour.rglob("*") if p.name.endswith(".part")]


def test_incremental_limits(settings: Settings) -> None:
    client = client_for(settings, max_image_bytes=5000, max_upload_bytes=30000)
    job = client.post("/v1/jobs", json={"upload": "incremental"}, headers=auth()).json()
    base = f"/v1/jobs/{job['id']}"
    assert_error(
        client.put(f"{base}/panos/a.jpg", content=jpeg_bytes(), headers=auth()),
        413,
        "image_too_large",
    )
    small = jpeg_bytes(512, 256)  # the smallest panorama accepted
    count = 0
    while True:
        answer = client.put(f"{base}/panos/p{count}.jpg", content=small, headers=auth())
        if answer.status_code != 201:
            break
        count += 1
    assert_error(answer, 413, "upload_too_large", "PANOPLAN_MAX_UPLOAD_BYTES")
    assert count == 30000 // len(small)
    assert_error(
        client.put(f"{base}/panos/x.gif", content=small, headers=auth()), 422, "invalid_filename"
    )


# --- states ----------------------------------------------------------------------------


def test_cancel_restart_delete(client: TestClient, settings: Settings, tour: Path) -> None:
    job = create(client, tour).json()
    base = f"/v1/jobs/{job['id']}"
    assert_error(client.post(f"{base}/restart", headers=auth()), 409, "wrong_state", "queued")
    cancelled = client.post(f"{base}/cancel", headers=auth())
    assert cancelled.status_code == 200 and cancelled.json()["state"] == "cancelled"
    assert cancelled.json()["error"]["code"] == "cancelled"
    assert cancelled.json()["expires_at"] is not None
    assert_error(client.post(f"{base}/cancel", headers=auth()), 409, "wrong_state", "cancelled")
    restarted = client.post(f"{base}/restart", headers=auth())
    assert restarted.status_code == 202 and restarted.json()["state"] == "queued"
    assert restarted.json()["error"] is None
    assert_error(
        client.get(f"{base}/floorplan.geojson", headers=auth()), 409, "not_ready", "queued"
    )
    assert client.delete(base, headers=auth()).status_code == 204
    assert not flow.job_paths(settings, job["id"]).root.exists()
    assert_error(client.get(base, headers=auth()), 404, "not_found")


def test_list_is_paginated_and_filtered(client: TestClient, tour: Path) -> None:
    ids = [create(client, tour).json()["id"] for _ in range(5)]
    client.post(f"/v1/jobs/{ids[0]}/cancel", headers=auth())
    seen = []
    cursor = None
    while True:
        page = client.get(
            "/v1/jobs",
            params={"limit": 2, **({"cursor": cursor} if cursor else {})},
            headers=auth(),
        ).json()
        seen += [j["id"] for j in page["jobs"]]
        cursor = page["next_cursor"]
        if not cursor:
            break
    assert sorted(seen) == sorted(ids) and len(seen) == 5
    cancelled = client.get("/v1/jobs?state=cancelled", headers=auth()).json()["jobs"]
    assert [j["id"] for j in cancelled] == [ids[0]]
    assert_error(client.get("/v1/jobs?state=done", headers=auth()), 422, "invalid_request", "state")
    # crafted cursors: not base64, not JSON, an id that is not a string
    for crafted in ("zzz", "bm9wZQ==", _cursor_of(["2026-01-01T00:00:00", 7])):
        answer = client.get("/v1/jobs", params={"cursor": crafted}, headers=auth())
        assert_error(answer, 422, "invalid_cursor")


def _cursor_of(value: object) -> str:
    import base64

    return base64.urlsafe_b64encode(json.dumps(value).encode()).decode()


def _write_results(settings: Settings, job_id: str) -> None:
    """Write results as the export stage would and mark the job succeeded."""
    out = flow.job_paths(settings, job_id).out
    out.mkdir(parents=True, exist_ok=True)
    alignments = [
        {
            "id": f"h{i}",
            "pano_a": f"p{i % 3}",
            "pano_b": f"p{i % 3 + 1}",
            "score": 1 - i / 20,
            "accepted": i < 5,
            "decision": None,
        }
        for i in range(20)
    ]
    (out / "alignments.json").write_text(json.dumps(alignments))
    (out / "floorplan.geojson").write_text('{"type": "FeatureCollection", "features": []}')
    (out / "report.json").write_text("{}")
    (out / "floorplan.png").write_bytes(png_bytes(8, 4))
    with session_scope(settings.resolved_database_url) as session:
        job = session.get(Job, job_id)
        if job.state in FINAL_STATES:  # an ended job runs again before it can succeed
            assert transitions.restart(session, job_id, job.state, job.generation, {}, {}, 0).won
        assert transitions.finish(session, settings, job_id, JobState.SUCCEEDED).won


def test_results_and_alignment_pages(client: TestClient, settings: Settings, tour: Path) -> None:
    job_id = create(client, tour).json()["id"]
    _write_results(settings, job_id)
    base = f"/v1/jobs/{job_id}"
    geo = client.get(f"{base}/floorplan.geojson", headers=auth())
    assert geo.status_code == 200 and geo.headers["content-type"] == "application/geo+json"
    assert client.get(f"{base}/floorplan.png", headers=auth()).content.startswith(b"\x89PNG")
    assert len(client.get(f"{base}/alignments.json", headers=auth()).json()) == 20
    items, cursor = [], None
    while True:
        params = {"limit": 3, **({"cursor": cursor} if cursor else {})}
        page = client.get(f"{base}/alignments", params=params, headers=auth()).json()
        items += page["items"]
        cursor = page["next_cursor"]
        if not cursor:
            break
    assert [a["id"] for a in items] == [f"h{i}" for i in range(20)]
    page = client.get(
        f"{base}/alignments?pano=p1&min_score=0.5&accepted=false", headers=auth()
    ).json()
    assert page["items"] and all(
        "p1" in (a["pano_a"], a["pano_b"]) and a["score"] >= 0.5 and not a["accepted"]
        for a in page["items"]
    )
    assert_error(client.get(f"{base}/alignments?cursor=zzz", headers=auth()), 422, "invalid_cursor")
    assert_error(
        client.get(f"{base}/alignments?min_score=3", headers=auth()),
        422,
        "invalid_request",
        "min_score",
    )
    assert_error(
        client.get(f"{base}/alignments/nope/preview.png", headers=auth()), 404, "not_found"
    )
    # Without the stage outputs (only result files here) there is nothing to draw from.
    preview = client.get(f"{base}/alignments/h0/preview.png", headers=auth())
    assert_error(preview, 409, "preview_unavailable", "restart")


def test_annotator_decisions_are_recorded(
    client: TestClient, settings: Settings, tour: Path
) -> None:
    job_id = create(client, tour).json()["id"]
    _write_results(settings, job_id)
    base = f"/v1/jobs/{job_id}/alignments"
    answer = client.patch(f"{base}/h3", json={"decision": "reject"}, headers=auth())
    assert answer.status_code == 200 and answer.json()["decision"] == "reject"
    assert (
        client.patch(f"{base}/h4", json={"decision": "accept"}, headers=auth()).status_code == 200
    )
    items = {
        a["id"]: a for a in client.get(f"/v1/jobs/{job_id}/alignments.json", headers=auth()).json()
    }
    assert items["h3"]["decision"] == "reject" and items["h4"]["decision"] == "accept"
    assert items["h5"]["decision"] is None and len(items) == 20
    assert (
        client.patch(f"{base}/h3", json={"decision": None}, headers=auth()).json()["decision"]
        is None
    )
    assert_error(
        client.patch(f"{base}/h3", json={"decision": "maybe"}, headers=auth()),
        422,
        "invalid_request",
    )
    assert_error(
        client.patch(f"{base}/nope", json={"decision": "accept"}, headers=auth()), 404, "not_found"
    )
    other = client.patch(f"{base}/h3", json={"decision": "accept"}, headers=auth(KEY_B))
    assert other.status_code == 404
    # What to review next: used alignments, most doubtful first, then the rest, best first.
    page = client.get(f"{base}?order=review&decided=false&limit=7", headers=auth()).json()
    assert [a["id"] for a in page["items"]] == ["h3", "h2", "h1", "h0", "h5", "h6", "h7"]
    assert page["total"] == 19  # only h4 is decided now (h3 was set back to null)


def test_re_solving_with_decisions_needs_a_succeeded_job_with_its_alignments(
    client: TestClient, settings: Settings, tour: Path
) -> None:
    job_id = create(client, tour).json()["id"]
    restart = f"/v1/jobs/{job_id}/restart"
    body = {"apply_decisions": True}
    client.post(f"/v1/jobs/{job_id}/cancel", headers=auth())
    assert_error(client.post(restart, json=body, headers=auth()), 409, "wrong_state", "cancelled")
    _write_results(settings, job_id)  # result files only, no stage outputs
    assert_error(
        client.post(restart, json=body, headers=auth()),
        409,
        "decisions_unavailable",
        "from scratch",
    )
    assert client.get(f"/v1/jobs/{job_id}", headers=auth()).json()["state"] == "succeeded"


def test_retention_removes_files_and_says_so(settings: Settings, tour: Path) -> None:
    from api.retention import remove_expired

    client = client_for(settings, retention_s=60)
    job_id = create(client, tour).json()["id"]
    _write_results(settings, job_id)
    job = client.get(f"/v1/jobs/{job_id}", headers=auth()).json()
    assert job["expires_at"] is not None and job["retention_seconds"] == 60
    assert remove_expired(settings) == []
    with session_scope(settings.resolved_database_url) as session:
        session.get(Job, job_id).expires_at = utcnow()
    assert remove_expired(settings) == [job_id]
    assert not flow.job_paths(settings, job_id).root.exists()
    job = client.get(f"/v1/jobs/{job_id}", headers=auth()).json()
    assert job["files_removed"] is True and "floorplan.png" not in job["links"]
    assert_error(
        client.get(f"/v1/jobs/{job_id}/floorplan.png", headers=auth()),
        410,
        "files_removed",
        "retention",
    )


def test_abandoned_incremental_uploads_expire(settings: Settings) -> None:
    import datetime as dt

    from api.retention import remove_expired

    settings = settings.model_copy(update={"upload_ttl_s": 3600})
    client = client_for(settings)
    old = client.post("/v1/jobs", json={"upload": "incremental"}, headers=auth()).json()
    fresh = client.post("/v1/jobs", json={"upload": "incremental"}, headers=auth()).json()
    for job in (old, fresh):
        put = client.put(f"/v1/jobs/{job['id']}/panos/a.jpg", content=jpeg_bytes(), headers=auth())
        assert put.status_code == 201
    with session_scope(settings.resolved_database_url) as session:
        session.get(Job, old["id"]).created_at = utcnow() - dt.timedelta(seconds=3601)
    remove_expired(settings)
    expired = client.get(f"/v1/jobs/{old['id']}", headers=auth()).json()
    assert expired["state"] == "failed" and expired["error"]["code"] == "upload_expired"
    assert "PANOPLAN_UPLOAD_TTL_S" in expired["error"]["message"]
    assert not flow.job_paths(settings, old["id"]).root.exists()
    assert_error(client.post(f"/v1/jobs/{old['id']}/commit", headers=auth()), 409, "wrong_state")
    # the fresh one is untouched
    assert client.get(f"/v1/jobs/{fresh['id']}", headers=auth()).json()["state"] == "uploading"
    assert (flow.job_paths(settings, fresh["id"]).tour / "panos" / "a.jpg").is_file()


def test_health_ready_metrics(client: TestClient, settings: Settings, tour: Path) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 503
    checks = ready.json()["checks"]
    assert checks["broker"]["ok"] and checks["data_dir"]["ok"] and checks["database"]["ok"]
    assert not checks["workers"]["ok"] and "no worker heartbeat" in checks["workers"]["problem"]
    assert str(settings.data_dir) not in ready.text and checks["data_dir"]["free_bytes"] > 0
    create(client, tour)
    text = client.get("/metrics").text
    assert 'panoplan_jobs{state="queued"} 1' in text
    assert "panoplan_queue_depth 1" in text and "panoplan_workers_alive 0" in text


def test_a_full_disk_answers_507_and_leaves_nothing(
    settings: Settings, tour: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno
    import shutil

    # Below the free-space floor: refused before anything is written, and /readyz says so.
    client = client_for(
        settings, min_free_bytes=shutil.disk_usage(settings.data_dir.parent).free * 2
    )
    assert_error(create(client, tour), 507, "insufficient_storage", "try again later")
    assert leftovers(settings) == []
    ready = client.get("/readyz").json()["checks"]["data_dir"]
    assert not ready["ok"] and "PANOPLAN_MIN_FREE_BYTES" in ready["problem"]
    # The disk filling up while the upload is written: the same answer, nothing half-written.
    client = client_for(settings)

    def full(self, data):  # noqa: ANN001
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_bytes", full)
    answer = create(client, tour)
    error = assert_error(answer, 507, "insufficient_storage")
    assert str(settings.data_dir) not in error["message"]
    monkeypatch.undo()
    assert leftovers(settings) == []


def test_openapi_and_error_shape(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    assert "/v1/jobs/{job_id}/alignments" in spec["paths"]
    assert "multipart/form-data" in spec["paths"]["/v1/jobs"]["post"]["requestBody"]["content"]
    assert_error(client.get("/v1/nothing"), 404, "not_found")
    # the one error shape the service sends, for every error every /v1 operation documents
    error_ref = {"$ref": "#/components/schemas/ErrorBody"}
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    for path, operations in spec["paths"].items():
        for method, operation in operations.items():
            answers = operation["responses"]
            if path.startswith("/v1/jobs"):
                assert {"401", "422"} <= set(answers), (method, path)
            for status, answer in answers.items():
                if status.startswith(("4", "5")) and path.startswith("/v1"):
                    assert answer["content"]["application/json"]["schema"] == error_ref
    job = spec["paths"]["/v1/jobs/{job_id}"]["get"]["responses"]["200"]
    assert job["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/JobRecord"
    }


def test_images_are_checked_by_content(settings: Settings) -> None:
    import cv2
    import numpy as np

    from api import uploads
    from api.errors import ApiError
    from pipeline import validate

    image = np.zeros((320, 640, 3), np.uint8)
    progressive = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    assert uploads.check_image(progressive, "a.jpg", settings).width == 640
    assert validate.image_size(png_bytes(100, 50), "png") == (100, 50)
    assert validate.image_size(jpeg_bytes(100, 50), "jpeg") == (100, 50)
    for data, name, code in [
        (png_bytes()[:400], "a.png", "undecodable_image"),  # truncated PNG
        (jpeg_bytes()[:-300], "a.jpg", "undecodable_image"),  # truncated JPEG
        (b"\xff\xd8\xff\xe0" + b"\0" * 100, "a.jpg", "undecodable_image"),  # no frame header
        (b"RIFF....WEBPVP8 ", "a.jpg", "unsupported_media_type"),
        (jpeg_bytes(768, 256), "a.jpg", "not_a_panorama"),  # 3:1
        (png_bytes(256, 128), "a.png", "not_a_panorama"),  # too small
    ]:
        with pytest.raises(ApiError) as refused:
            uploads.check_image(data, name, settings)
        assert refused.value.code == code, (name, refused.value.message)

"""deploy/: every file parses; Kubernetes manifests validate against the API schemas (offline)."""

from __future__ import annotations

import re

import pytest
import yaml

from tests.conftest import ROOT

DEPLOY = ROOT / "deploy"
K8S_VERSION = "1.30"  # bundled with kubernetes-validate; no cluster needed


def test_dockerfile_is_well_formed() -> None:
    text = (DEPLOY / "Dockerfile").read_text()
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    instructions = {ln.split()[0] for ln in lines if not ln.startswith((" ", "\t"))}
    assert instructions <= {"ARG", "FROM", "RUN", "WORKDIR", "COPY", "ENV", "USER", "VOLUME", "EXPOSE", "HEALTHCHECK",
                            "CMD"}, instructions
    assert len(re.findall(r"^FROM ", text, re.M)) == 2 and "EXPOSE 8000" in text
    assert "OPENCL" in text and "nvidia.icd" in text and "pocl" in text
    for src in re.findall(r"^COPY (?!--from)(\S+)", text, re.M):
        assert (ROOT / src).exists(), src


def test_compose_file() -> None:
    """Two replicas over one PostgreSQL store (migrated once before they start), a cache at the edge."""
    doc = yaml.safe_load((DEPLOY / "docker-compose.yml").read_text())
    services = doc["services"]
    assert {"db", "migrate", "service", "proxy", "scheduler", "worker"} <= set(services)
    assert "store" in doc["volumes"] and "db" in doc["volumes"]
    assert any("8786" in " ".join(s.get("command", [])) for s in services.values())
    svc = services["service"]
    assert svc["healthcheck"]["test"][-1].endswith("/readyz") and svc["deploy"]["replicas"] >= 2
    assert svc["environment"]["TERRASHADE_STORE"].startswith("postgresql://terrashade@db:")
    assert services["migrate"]["command"] == ["terrashade", "db", "upgrade"]
    assert svc["depends_on"]["migrate"]["condition"] == "service_completed_successfully"
    assert "PGPASSWORD" in svc["environment"] and "password" not in svc["environment"]["TERRASHADE_STORE"]
    d = nginx_directives(NGINX.read_text())
    assert d["proxy_cache"] == [["terrashade_tiles"]] and d["proxy_cache_revalidate"] == [["on"]]


@pytest.mark.parametrize("name", ["service.yaml", "single.yaml", "dask.yaml", "replicated.yaml", "postgres.yaml"])
def test_kubernetes_manifests_validate(name: str) -> None:
    kv = pytest.importorskip("kubernetes_validate")
    docs = [d for d in yaml.safe_load_all((DEPLOY / "k8s" / name).read_text()) if d]
    assert docs
    for d in docs:
        kv.validate(d, K8S_VERSION, strict=True)
    kinds = {d["kind"] for d in docs}
    want = {"service.yaml": {"Service", "Ingress"}, "single.yaml": {"Deployment", "PersistentVolumeClaim"},
            "dask.yaml": {"Deployment", "Service"}, "replicated.yaml": {"Deployment", "PodDisruptionBudget"},
            "postgres.yaml": {"StatefulSet", "Service"}}
    assert want[name] <= kinds
    if name in ("single.yaml", "replicated.yaml"):
        dep = next(d for d in docs if d["kind"] == "Deployment")["spec"]
        c = dep["template"]["spec"]["containers"][0]
        assert c["readinessProbe"]["httpGet"]["path"] == "/readyz"
        assert c["livenessProbe"]["httpGet"]["path"] == "/healthz"
    if name == "replicated.yaml":  # several replicas, the store's URL and password from a Secret
        assert dep["replicas"] >= 2
        env = {e["name"]: e for e in c["env"]}
        assert env["TERRASHADE_STORE"]["valueFrom"]["secretKeyRef"]["name"] == "terrashade-db"
        assert env["PGPASSWORD"]["valueFrom"]["secretKeyRef"]["key"] == "password"


def test_every_service_setting_is_documented() -> None:
    from terrashade.service.settings import Settings

    text = (DEPLOY / "README.md").read_text()
    for name in Settings.model_fields:
        assert f"TERRASHADE_{name.upper()}" in text, name


NGINX = DEPLOY / "nginx" / "nginx.conf"


def nginx_directives(text: str) -> dict[str, list[list[str]]]:
    """Every simple directive of an nginx configuration: name -> the argument lists of its uses."""
    out: dict[str, list[list[str]]] = {}
    body = "\n".join(ln.split("#", 1)[0] for ln in text.splitlines())
    for stmt in re.split(r"[;{}]", body):
        words = stmt.split()
        if words:
            out.setdefault(words[0], []).append(words[1:])
    return out


def _bytes(v: str) -> int:
    return int(v[:-1]) * {"k": 1 << 10, "m": 1 << 20}[v[-1].lower()] if v[-1].isalpha() else int(v)


def test_the_proxy_puts_the_services_bounds_on_its_doors() -> None:
    """deploy/nginx: the edge's limits are the service's own (issue 25), so the two cannot drift."""
    from terrashade.service import facts
    from terrashade.service.settings import Settings

    d = nginx_directives(NGINX.read_text())
    s = Settings()
    assert float(d["client_header_timeout"][0][0].rstrip("s")) == facts.HEADER_TIMEOUT_S
    assert float(d["keepalive_timeout"][0][0].rstrip("s")) == facts.KEEP_ALIVE_S
    n, size = d["large_client_header_buffers"][0]
    assert _bytes(size) == facts.MAX_HEAD_BYTES
    assert _bytes(d["client_max_body_size"][0][0]) == s.max_upload_bytes
    limits = {a[0]: int(a[1]) for a in d["limit_conn"]}
    assert limits["terrashade_all"] == s.max_connections and limits["terrashade_peer"] < s.max_connections
    assert d["proxy_request_buffering"] == [["on"]]
    compose = yaml.safe_load((DEPLOY / "docker-compose.yml").read_text())["services"]
    proxy = compose["proxy"]
    assert any(v.startswith("./nginx/nginx.conf:") for v in proxy["volumes"]) and "8080:8080" in proxy["ports"]
    assert "ports" not in compose["service"]  # reached through the proxy only
    assert d["upstream"] == [["terrashade"]] and d["server"][0] == ["service:8000"]


def test_nginx_in_front_of_a_server(tmp_path) -> None:
    """The proxy configuration run by Debian's nginx in front of a real server: tiles and their 304s
    pass with the service's headers, an oversized body is refused at the edge without reaching the
    service, and an unfinished request head is dropped (its timer shortened to 1 s here)."""
    import os
    import shutil
    import socket
    import subprocess
    import time

    import httpx

    from tests.service.conftest import running_server

    exe = shutil.which("nginx") or ("/usr/sbin/nginx" if os.path.exists("/usr/sbin/nginx") else None)
    if exe is None:
        pytest.skip("nginx is not installed (Debian: nginx-light; .ci/run installs it)")
    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        pport = so.getsockname()[1]
    with running_server(tmp_path) as (base, _app):
        conf = NGINX.read_text()
        conf = conf.replace("server service:8000;", f"server {base.rsplit('/', 1)[1]};")
        conf = conf.replace("listen 8080;", f"listen 127.0.0.1:{pport};").replace("/tmp/nginx", str(tmp_path / "ng"))
        conf = conf.replace("client_header_timeout 10s;", "client_header_timeout 1s;")
        if os.geteuid() == 0:  # the workers would run as nobody, who cannot enter tmp_path
            conf = "user root;\n" + conf
        (tmp_path / "nginx.conf").write_text(conf)
        proc = subprocess.Popen([exe, "-p", str(tmp_path), "-c", str(tmp_path / "nginx.conf"), "-g", "daemon off;"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        try:
            edge = f"http://127.0.0.1:{pport}"
            for _ in range(100):
                try:
                    if httpx.get(edge + "/healthz", timeout=2).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
                time.sleep(0.1)
            url = edge + "/layers/sierra/tiles/WebMercatorQuad/11/345/793.png"
            q = {"datetime": "2026-12-13T18:00Z"}
            r = httpx.get(url, params=q, timeout=120)
            assert r.status_code == 200 and r.headers["content-type"] == "image/png"
            direct = httpx.get(base + "/layers/sierra/tiles/WebMercatorQuad/11/345/793.png", params=q, timeout=60)
            assert r.headers["etag"] == direct.headers["etag"] and r.content == direct.content
            assert r.headers["cache-control"] == direct.headers["cache-control"]
            again = httpx.get(url, params=q, headers={"If-None-Match": r.headers["etag"]}, timeout=30)
            assert again.status_code == 304 and again.headers["etag"] == r.headers["etag"]
            kept = httpx.get(url, params=q, timeout=30)  # the edge's cache keeps a public tile, its bytes and ETag
            assert r.headers["x-cache-status"] == "MISS" and kept.headers["x-cache-status"] == "HIT"
            assert kept.content == r.content and kept.headers["etag"] == r.headers["etag"]
            with socket.create_connection(("127.0.0.1", pport)) as big:
                big.sendall(b"PUT /layers/sierra/blockers HTTP/1.1\r\nHost: x\r\nContent-Length: 104857600\r\n\r\n")
                big.settimeout(5)
                assert big.recv(100).startswith(b"HTTP/1.1 413")
            with socket.create_connection(("127.0.0.1", pport)) as slow:
                slow.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
                slow.settimeout(5)
                t0 = time.perf_counter()
                data = slow.recv(100)
                assert (data == b"" or data.startswith(b"HTTP/1.1 408")) and time.perf_counter() - t0 < 3
            bad = httpx.get(edge + "/layers/sierra/tiles/WebMercatorQuad/11/345/793.gif", timeout=30)
            assert bad.status_code == 422 and "detail" in bad.json()  # the service's own JSON error
        finally:
            proc.terminate()
            proc.wait(10)

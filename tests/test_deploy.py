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
    doc = yaml.safe_load((DEPLOY / "docker-compose.yml").read_text())
    assert {"service", "scheduler", "worker"} <= set(doc["services"])
    assert "store" in doc["volumes"]
    assert any("8786" in " ".join(s.get("command", [])) for s in doc["services"].values())
    assert doc["services"]["service"]["healthcheck"]["test"][-1].endswith("/readyz")


@pytest.mark.parametrize("name", ["service.yaml", "dask.yaml"])
def test_kubernetes_manifests_validate(name: str) -> None:
    kv = pytest.importorskip("kubernetes_validate")
    docs = [d for d in yaml.safe_load_all((DEPLOY / "k8s" / name).read_text()) if d]
    assert docs
    for d in docs:
        kv.validate(d, K8S_VERSION, strict=True)
    kinds = {d["kind"] for d in docs}
    assert "Deployment" in kinds and "Service" in kinds
    if name == "service.yaml":
        c = next(d for d in docs if d["kind"] == "Deployment")["spec"]["template"]["spec"]["containers"][0]
        assert c["readinessProbe"]["httpGet"]["path"] == "/readyz"
        assert c["livenessProbe"]["httpGet"]["path"] == "/healthz"


def test_every_service_setting_is_documented() -> None:
    from service.settings import Settings

    text = (DEPLOY / "README.md").read_text()
    for name in Settings.model_fields:
        assert f"TERRASHADE_{name.upper()}" in text, name

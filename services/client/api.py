"""CefClient: the campaign service over HTTP."""

from __future__ import annotations

import builtins
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

FINAL = ("succeeded", "failed", "cancelled")


class CefError(Exception):
    """The service refused a request; ``detail`` is its list of {field, message, allowed}."""

    def __init__(self, status: int, detail: list[dict]):
        self.status, self.detail = status, detail
        words = "; ".join(
            f"{d.get('field')}: {d.get('message')}" + (f" (allowed: {d['allowed']})" if d.get("allowed") else "")
            for d in detail
        )
        super().__init__(f"HTTP {status}: {words}")


def default_key(data_dir: str | Path | None = None) -> str | None:
    """$CEF_API_KEY, else the embedded default's key file ``<data dir>/api-key``
    (``data_dir``, else $CEF_DATA_DIR, else ./.cef), else None."""
    if os.environ.get("CEF_API_KEY"):
        return os.environ["CEF_API_KEY"].strip()
    base = Path(data_dir or os.environ.get("CEF_DATA_DIR") or ".cef")
    try:
        return (base / "api-key").read_text().strip() or None
    except OSError:
        return None


# The progress counts a watcher shows in each phase.
_COUNTED_IN = {"queued": "prepare", "prepare": "prepare", "phase1": "phase1", "phase2": "phase2",
               "report": "report", "done": "report"}


class CefClient:
    """``url`` defaults to $CEF_URL or http://127.0.0.1:8000, ``key`` to ``default_key()``
    ($CEF_API_KEY, then the key file in $CEF_DATA_DIR)."""

    def __init__(self, url: str | None = None, key: str | None = None, timeout: float = 60.0,
                 data_dir: str | Path | None = None):
        self.url = (url or os.environ.get("CEF_URL") or "http://127.0.0.1:8000").rstrip("/")
        key = key or default_key(data_dir)
        headers = {"Authorization": f"Bearer {key}"} if key else {}
        self._http = httpx.Client(base_url=f"{self.url}/v1", headers=headers, timeout=timeout)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "CefClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _request(self, method: str, path: str, **kwargs) -> httpx.Response:
        response = self._http.request(method, path, **kwargs)
        if response.status_code >= 400:
            try:
                detail = response.json()["detail"]
            except (ValueError, KeyError, TypeError):
                detail = [{"field": "response", "message": response.text[:200]}]
            raise CefError(response.status_code, detail)
        return response

    def health(self) -> dict:
        return self._request("GET", "/healthz").json()

    def catalog(self) -> dict:
        return self._request("GET", "/catalog").json()

    def submit(self, spec: dict[str, Any]) -> dict:
        return self._request("POST", "/campaigns", json=spec).json()

    def upload_robot(self, path: str | Path, end_link: str | None = None) -> dict:
        """POST /robots: a .urdf, or a .zip with the URDF and its meshes (SPEC §16)."""
        path = Path(path)
        data = {"end_link": end_link} if end_link else {}
        with open(path, "rb") as fh:
            return self._request("POST", "/robots", files={"file": (path.name, fh)}, data=data).json()

    def robots(self) -> dict:
        """GET /robots: the built-ins and this key's uploads."""
        return self._request("GET", "/robots").json()

    def list(self, limit: int = 50, offset: int = 0) -> dict:
        return self._request("GET", "/campaigns", params={"limit": limit, "offset": offset}).json()

    def status(self, campaign_id: str) -> dict:
        return self._request("GET", f"/campaigns/{campaign_id}").json()

    def cancel(self, campaign_id: str) -> dict:
        return self._request("POST", f"/campaigns/{campaign_id}/cancel").json()

    def delete(self, campaign_id: str) -> None:
        """Delete a finished, failed or cancelled campaign and the results only it uses."""
        self._request("DELETE", f"/campaigns/{campaign_id}")

    def wait(self, campaign_id: str, *, interval: float = 0.5, timeout: float | None = None,
             on_status: Callable[[dict], None] | None = None) -> dict:
        """Poll until the campaign succeeded, failed or was cancelled; return its last status."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            status = self.status(campaign_id)
            if on_status:
                on_status(status)
            if status["status"] in FINAL:
                return status
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"campaign {campaign_id} still {status['status']} after {timeout} s")
            time.sleep(interval)

    def watch(self, campaign_id: str, *, interval: float = 0.5, timeout: float | None = None, stream=None) -> dict:
        """``wait`` with a tqdm progress bar on ``stream`` (default stderr): 0..100 % of the
        whole campaign, phase and row counts in the label. When ``stream`` is not a
        terminal (a log, CI), one line per phase instead of a bar redrawn in place."""
        from tqdm import tqdm

        stream = stream or sys.stderr

        def label(status: dict) -> str:
            p = status["progress"]
            rows = p[_COUNTED_IN.get(status["phase"], "phase1")]
            # No counts before there is anything to count (queued; a motion set already swept).
            counts = f" {rows['done']}/{rows['total']}" if rows["total"] else ""
            return f"{status['status']} {status['phase']}{counts}"

        if not stream.isatty():
            seen: list[tuple[str, str]] = []

            def log(status: dict) -> None:
                if not seen or seen[-1] != (status["status"], status["phase"]):
                    seen.append((status["status"], status["phase"]))
                    print(f"{label(status)}  {100 * status['progress']['fraction']:.0f}%", file=stream, flush=True)

            return self.wait(campaign_id, interval=interval, timeout=timeout, on_status=log)

        with tqdm(total=100, unit="%", file=stream, bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f}% [{elapsed}]") as bar:

            def show(status: dict) -> None:
                bar.set_description(label(status))
                bar.n = round(100 * status["progress"]["fraction"], 1)
                bar.refresh()

            return self.wait(campaign_id, interval=interval, timeout=timeout, on_status=show)

    def report(self, campaign_id: str, part: str = "report.json") -> Any:
        """report.json (default), a slice (``cef-groups``, ``sdc``, ``fit``, ``sil``,
        ``mitigation``) or ``report.html`` (as text)."""
        if part == "report.json":
            return self._request("GET", f"/campaigns/{campaign_id}/files/report.json").json()
        response = self._request("GET", f"/campaigns/{campaign_id}/{part}")
        return response.text if part == "report.html" else response.json()

    def placement(self, campaign_id: str, budget: float, heuristic: str = "cef", *,
                  density: str | None = None, csv: bool = False) -> Any:
        params = {"budget": budget, "heuristic": heuristic, "format": "csv" if csv else "json"}
        if density:
            params["density"] = density
        response = self._request("GET", f"/campaigns/{campaign_id}/placement", params=params)
        return response.text if csv else response.json()

    def files(self, campaign_id: str) -> builtins.list[str]:  # builtins: the method list shadows it here
        return self._request("GET", f"/campaigns/{campaign_id}/files").json()["files"]

    def download(self, campaign_id: str, name: str, out_dir: str | Path = ".") -> Path:
        """Stream one bundle file into ``out_dir``; returns its path."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        target = out / Path(name).name
        with self._http.stream("GET", f"/campaigns/{campaign_id}/files/{name}") as response:
            if response.status_code >= 400:
                response.read()
                raise CefError(response.status_code, response.json().get("detail", []))
            with open(target, "wb") as fh:
                for chunk in response.iter_bytes():
                    fh.write(chunk)
        return target

    def download_all(self, campaign_id: str, out_dir: str | Path = ".") -> builtins.list[Path]:
        return [self.download(campaign_id, name, out_dir) for name in self.files(campaign_id)]

    # Studies (SPEC §14) ----------------------------------------------------------------

    def study_submit(self, study: dict[str, Any]) -> dict:
        return self._request("POST", "/studies", json=study).json()

    def study_list(self, limit: int = 50, offset: int = 0) -> dict:
        return self._request("GET", "/studies", params={"limit": limit, "offset": offset}).json()

    def study_status(self, study_id: str) -> dict:
        return self._request("GET", f"/studies/{study_id}").json()

    def study_cancel(self, study_id: str) -> dict:
        return self._request("POST", f"/studies/{study_id}/cancel").json()

    def study_wait(self, study_id: str, *, interval: float = 1.0, timeout: float | None = None,
                   on_status: Callable[[dict], None] | None = None) -> dict:
        """Poll until the study succeeded, failed or was cancelled; return its last status."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            status = self.study_status(study_id)
            if on_status:
                on_status(status)
            if status["status"] in FINAL:
                return status
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"study {study_id} still {status['status']} after {timeout} s")
            time.sleep(interval)

    def study_watch(self, study_id: str, *, interval: float = 1.0, timeout: float | None = None, stream=None) -> dict:
        """``study_wait`` with a tqdm bar over all campaigns (a line per change of the
        campaign counts when ``stream`` is not a terminal)."""
        from tqdm import tqdm

        stream = stream or sys.stderr

        def label(status: dict) -> str:
            p = status["progress"]
            return (f"{status['status']} {p['succeeded']}/{p['campaigns']} campaigns done"
                    + (f", {p['running']} running" if p["running"] else "")
                    + (f", {p['failed'] + p['cancelled']} failed or cancelled" if p["failed"] + p["cancelled"] else ""))

        if not stream.isatty():
            seen: list[str] = []

            def log(status: dict) -> None:
                if not seen or seen[-1] != label(status):
                    seen.append(label(status))
                    print(f"{label(status)}  {100 * status['progress']['fraction']:.0f}%", file=stream, flush=True)

            return self.study_wait(study_id, interval=interval, timeout=timeout, on_status=log)

        with tqdm(total=100, unit="%", file=stream, bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f}% [{elapsed}]") as bar:

            def show(status: dict) -> None:
                bar.set_description(label(status))
                bar.n = round(100 * status["progress"]["fraction"], 1)
                bar.refresh()

            return self.study_wait(study_id, interval=interval, timeout=timeout, on_status=show)

    def study_report(self, study_id: str, name: str = "report.json") -> bytes:
        """One study report file (``report.json``, ``report.html``, ``table.csv``) as bytes."""
        return self._request("GET", f"/studies/{study_id}/{name}").content

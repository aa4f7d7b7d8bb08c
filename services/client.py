"""A small httpx client of the motionlearn API (used by the CLI's service commands)."""

from __future__ import annotations

import hashlib
import os
import uuid
from pathlib import Path
from typing import Any

import httpx

DEFAULT_URL = "http://127.0.0.1:8000"
URL_ENV = "MOTIONLEARN_URL"
TOKEN_ENV = "MOTIONLEARN_API_TOKEN"
KEEPALIVE_SECONDS = 10.0
"""How long the client keeps an idle connection: less than the server's keep-alive (Settings.keep_alive_seconds)."""


class ApiError(Exception):
    """A non-2xx answer: its status code and the JSON ``detail``."""

    def __init__(self, status_code: int, detail: Any):
        self.status_code = status_code
        self.detail = detail
        super().__init__(f"HTTP {status_code}: {format_detail(detail)}")


def format_detail(detail: Any) -> str:
    """One line per problem; a 422's errors as ``field: message``."""
    if isinstance(detail, list):
        lines = []
        for err in detail:
            if isinstance(err, dict):
                field = err.get("field") or ".".join(str(p) for p in err.get("loc", ()))
                msg = str(err.get("msg", ""))
                lines.append(msg if msg.startswith(f"{field}:") or not field else f"{field}: {msg}")
            else:
                lines.append(str(err))
        return "\n".join(lines)
    return str(detail)


class Client:
    """``Client(url, token)``: each method is one request; errors raise ApiError (or httpx.TransportError)."""

    def __init__(
        self,
        url: str | None = None,
        token: str | None = None,
        timeout: float = 30.0,
        transport: httpx.BaseTransport | None = None,
    ):
        self.url = (url or os.environ.get(URL_ENV) or DEFAULT_URL).rstrip("/")
        token = token if token is not None else os.environ.get(TOKEN_ENV)
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(
            base_url=self.url,
            headers=headers,
            timeout=timeout,
            # an idle connection is dropped well before the server's keep-alive (30 s) would close it
            limits=httpx.Limits(keepalive_expiry=KEEPALIVE_SECONDS),
            # retries of failed connections; a kept-alive connection the server closed meanwhile: _send
            transport=transport or httpx.HTTPTransport(retries=2),
        )
        self.http.send = self._send_retrying(self.http.send)  # type: ignore[method-assign]

    @staticmethod
    def _send_retrying(send):
        """httpx's send, once more on a fresh connection when a kept-alive one turned out closed (the server's
        keep-alive ended as the request left: RemoteProtocolError / ReadError before any answer). Every request
        of this client is safe to repeat: reads, a submit with its Idempotency-Key, a cancel."""

        def retrying(request: httpx.Request, **kwargs: Any) -> httpx.Response:
            try:
                return send(request, **kwargs)
            except (httpx.RemoteProtocolError, httpx.ReadError, httpx.WriteError):
                return send(request, **kwargs)

        return retrying

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- plumbing

    def _check(self, response: httpx.Response) -> httpx.Response:
        if response.status_code >= 400:
            try:
                detail = response.json().get("detail", response.text)
            except ValueError:
                detail = response.text or response.reason_phrase
            raise ApiError(response.status_code, detail)
        return response

    def _get(self, path: str, **kwargs: Any) -> Any:
        return self._check(self.http.get(path, **kwargs)).json()

    # ---------------------------------------------------------------- endpoints

    def submit(self, spec: dict[str, Any], idempotency_key: str | None = None) -> dict[str, Any]:
        """POST /experiments; the same key (a fresh one by default) makes retries return the same experiment."""
        key = idempotency_key or uuid.uuid4().hex
        return self._check(self.http.post("/experiments", json=spec, headers={"Idempotency-Key": key})).json()

    def experiment(
        self, experiment_id: str, *, wait: float | None = None, etag: str | None = None
    ) -> tuple[dict[str, Any] | None, str | None]:
        """GET /experiments/{id}: (body, ETag); body None when ``etag`` is still current (304).

        With ``wait``, the server holds the request until the experiment changes or ``wait`` seconds pass.
        """
        params = {"wait": wait} if wait else None
        headers = {"If-None-Match": etag} if etag else None
        kwargs: dict[str, Any] = {"params": params, "headers": headers}
        if wait:  # the server may hold the answer for ``wait`` seconds
            kwargs["timeout"] = httpx.Timeout((self.http.timeout.read or 30.0) + wait)
        response = self._check(self.http.get(f"/experiments/{experiment_id}", **kwargs))
        if response.status_code == 304:
            return None, response.headers.get("ETag", etag)
        return response.json(), response.headers.get("ETag")

    def experiments(
        self,
        status: str | None = None,
        limit: int = 50,
        offset: int = 0,
        *,
        protocol: str | None = None,
        tag: str | None = None,
        query: str | None = None,
        sort: str | None = None,
        order: str | None = None,
        cursor: str | None = None,
        filter: str | None = None,
    ) -> dict[str, Any]:
        """GET /experiments: a page, filtered (status, protocol, tag, a text query, a ``filter`` of the query
        language: docs/api.md) and sorted; the page after ``cursor`` (the previous page's ``next_cursor``) or at
        ``offset``."""
        params: dict[str, Any] = {"limit": limit}
        for key, value in (
            ("offset", offset),
            ("cursor", cursor),
            ("status", status),
            ("protocol", protocol),
            ("tag", tag),
            ("q", query),
            ("filter", filter),
            ("sort", sort),
            ("order", order),
        ):
            if value:
                params[key] = value
        return self._get("/experiments", params=params)

    def update(self, experiment_id: str, **fields: Any) -> dict[str, Any]:
        """PATCH /experiments/{id} with the fields given (name, tags, notes; None clears name or notes)."""
        return self._check(self.http.patch(f"/experiments/{experiment_id}", json=fields)).json()

    def compare(self, experiment_ids: list[str]) -> dict[str, Any]:
        return self._get("/compare", params={"ids": ",".join(experiment_ids)})

    def estimate(self, spec: dict[str, Any]) -> dict[str, Any]:
        return self._check(self.http.post("/experiments/estimate", json=spec)).json()

    def results(self, experiment_id: str) -> dict[str, Any]:
        return self._get(f"/experiments/{experiment_id}/results")

    def results_csv(self, experiment_id: str) -> str:
        return self._check(self.http.get(f"/experiments/{experiment_id}/results.csv")).text

    def across(self, experiment_ids: list[str], x: str, metric: str) -> dict[str, Any]:
        """GET /across: ``metric`` against ``x`` over the experiments' runs (motionlearn/report/across.py)."""
        return self._get("/across", params={"ids": ",".join(experiment_ids), "x": x, "metric": metric})

    def export_csv(self, experiment_ids: list[str]) -> str:
        """GET /export.csv: the experiments' succeeded runs in long form (motionlearn/report/export.py)."""
        return self._check(self.http.get("/export.csv", params={"ids": ",".join(experiment_ids)})).text

    def runs_page(
        self,
        experiment_id: str,
        *,
        status: str | None = None,
        cell: int | None = None,
        limit: int | None = None,
        cursor: str | None = None,
    ) -> dict[str, Any]:
        """One page of GET /experiments/{id}/runs: ``{"items", "limit", "next", "next_cursor"}``."""
        params = {
            k: v for k, v in (("status", status), ("cell", cell), ("limit", limit), ("cursor", cursor)) if v is not None
        }
        return self._get(f"/experiments/{experiment_id}/runs", params=params)

    def runs(self, experiment_id: str, *, status: str | None = None, cell: int | None = None) -> list[dict[str, Any]]:
        """Every run (following the pages' ``next`` links)."""
        page = self.runs_page(experiment_id, status=status, cell=cell, limit=1000)
        items = list(page["items"])
        while page["next"]:
            page = self._get(page["next"])
            items += page["items"]
        return items

    def run(self, run_id: str) -> dict[str, Any]:
        return self._get(f"/runs/{run_id}")

    def cancel(self, experiment_id: str) -> dict[str, Any]:
        return self._check(self.http.post(f"/experiments/{experiment_id}/cancel")).json()

    def protocols(self) -> dict[str, Any]:
        return self._get("/protocols")

    def health(self) -> dict[str, Any]:
        response = self.http.get("/healthz")
        if response.status_code == 503:
            return response.json()
        return self._check(response).json()

    def download_weights(self, run_id: str, out: Path) -> str:
        """Stream GET /runs/{id}/weights into ``out``; verify the sha256 the server states; return it.

        The file appears only once complete and verified (written beside it, then renamed).
        """
        out = Path(out)
        partial = out.with_name(out.name + ".part")
        digest = hashlib.sha256()
        with self.http.stream("GET", f"/runs/{run_id}/weights") as response:
            if response.status_code >= 400:
                response.read()
                self._check(response)
            expected = response.headers.get("X-Content-SHA256") or response.headers.get("ETag", "").strip('"')
            with partial.open("wb") as fh:
                for chunk in response.iter_bytes():
                    digest.update(chunk)
                    fh.write(chunk)
        actual = digest.hexdigest()
        if not expected or actual != expected.lower():
            partial.unlink(missing_ok=True)
            raise ValueError(
                f"sha256 mismatch for run {run_id}: the server states {expected or 'nothing'}, the download is {actual}"
            )
        partial.replace(out)
        return actual

"""A library through the service's HTTP API, as one mentor: what the teleoperation
process (:mod:`.teleop_app`) holds for a session, so that it reaches the library the way
any client does, with the mentor's own token, and never shares the API's process."""
from __future__ import annotations

import asyncio
import json
import urllib.error
import urllib.parse
import urllib.request
import uuid

from fastapi import HTTPException

from ..space import StateSpace

API_SECONDS = 30.0  # the longest an API call may take (an upload waits for its commit)


def usable_token(token):
    """Whether ``token`` can travel in a header at all (printable ASCII): anything else
    is no token of ours, refused before a request is made (an HTTP library would raise,
    its message quoting the token)."""
    return bool(token) and all(" " < c < "\x7f" for c in token)


class ApiLibrary:
    """Library ``name`` through the API at ``api`` (``http://host:port``), as the mentor
    whose ``token`` this is: what :func:`.teleop_socket.run_session` asks of a library
    (``space``, ``upload``, ``status``, ``mine``, ``routes_from``). A refusal of the API
    is raised as the HTTPException it answered; an API that does not answer as a 503.
    :meth:`connect` first."""

    def __init__(self, api, name, token):
        if not usable_token(token):
            raise HTTPException(401, "unknown API token")
        self.api, self.name, self.token = api.rstrip("/"), name, token
        self.mentor = self.space = self.controls = None
        self._path = "/v1/libraries/" + urllib.parse.quote(name, safe="")

    def _call(self, method, path, body=None, library=False, headers=None):
        url = self.api + path + ("?" + urllib.parse.urlencode({"library": self.name})
                                 if library else "")
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(url, data=data, method=method, headers={
            "Authorization": f"Bearer {self.token}", "Content-Type": "application/json",
            **(headers or {})})
        try:
            with urllib.request.urlopen(req, timeout=API_SECONDS) as r:
                return json.loads(r.read())
        except urllib.error.HTTPError as e:
            try:
                detail = json.loads(e.read()).get("detail", e.reason)
            except (ValueError, AttributeError):
                detail = e.reason
            raise HTTPException(e.code, detail) from None
        except (OSError, ValueError) as e:  # not listening, too slow, not JSON
            raise HTTPException(503, f"the service's API does not answer ({e})") from None

    def connect(self):
        """Who the token is (the API checks it and its rate) and the library's spaces."""
        self.mentor = self._call("GET", "/v1/me")["mentor"]
        stats = self._call("GET", self._path)
        self.space = StateSpace.from_dict(stats["space"])
        self.controls = StateSpace.from_dict(stats["controls"])
        return self

    async def upload(self, demo, key=None):
        """Store ``demo`` (its mentor must be the token's). Under an idempotency key of
        its own (``key``, else a fresh one), so that the one retry, after an API that
        did not answer, cannot store it twice."""
        h = {"Idempotency-Key": key or uuid.uuid4().hex}
        for last in (False, True):
            try:
                return await asyncio.to_thread(self._call, "POST", "/v1/demonstrations",
                                               demo.to_dict(), True, h)
            except HTTPException as e:
                if last or e.status_code != 503:
                    raise

    def status(self, demo_id):
        return self._call("GET", f"/v1/demonstrations/{int(demo_id)}", library=True)

    def mine(self, mentor):
        """The demonstrations of ``mentor``, who is the token's (the API answers only
        for the token's own)."""
        r = self._call("GET", self._path + "/demonstrations")
        if r["mentor"] != mentor:
            raise HTTPException(403, f"this token is {r['mentor']!r}'s, not {mentor!r}'s")
        return r["demonstrations"]

    def routes_from(self, start, goal):
        try:
            self._call("POST", self._path + "/route",
                       {"start": [float(v) for v in start], "goal": goal})
            return True
        except HTTPException as e:
            if e.status_code == 404:  # no route (the library was there a moment ago)
                return False
            raise

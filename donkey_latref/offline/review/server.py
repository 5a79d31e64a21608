"""The review's local web app: the standard library's ThreadingHTTPServer, nothing fetched from outside.

What it serves: the page (``static/``), one JSON API per tub, and the tub's own images by record
index (``/img/TUB/_INDEX``: the path comes from the tub's catalog, never from the request).

Who it serves: every request carries the random token printed in the URL (``?t=`` or the
``X-Latref-Token`` header); its Host must be the address the server was started on (no DNS
rebinding) and any Origin / Fetch metadata must be the page's own (no cross-site writes from
another page the owner has open); a write must also be JSON. A request that fails is a JSON
``{"error": "..."}`` the page shows, never a server traceback.
"""
import hmac
import ipaddress
import json
import logging
import secrets
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from donkey_latref.errors import LatrefError

logger = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
STATIC_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                ".css": "text/css; charset=utf-8"}
IMAGE_TYPES = {".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".png": "image/png"}
MAX_BODY = 64 * 1024


class Refused(Exception):
    def __init__(self, status, message):
        super().__init__(message)
        self.status = status


class ReviewServer(ThreadingHTTPServer):
    """Serves the review of ``reviews`` (a list of ``decisions.TubReview``)."""

    daemon_threads = True

    def __init__(self, reviews, host="127.0.0.1", port=0, token=None):
        self.reviews = list(reviews)
        self.token = token or secrets.token_urlsafe(24)
        self.bind_host = host
        try:
            super().__init__((host, port), Handler)
        except OSError as exc:
            raise LatrefError("cannot listen on %s:%s: %s%s" % (host, port, exc.strerror or exc,
                                                                "; pass another --port" if port else ""))
        self.port = self.server_address[1]
        self.allowed_hosts = _allowed_hosts(host, self.port)
        for review in self.reviews:                 # the timelines encoded before the first page asks
            review.overview_json()

    @property
    def url(self):
        host = self.bind_host
        if _is_wildcard(host):
            host = "127.0.0.1"
        if ":" in host:
            host = "[%s]" % host
        return "http://%s:%d/?t=%s" % (host, self.port, self.token)

    def handle_error(self, request, client_address):
        """A page that went away mid-request is no error; anything else is logged, never printed raw."""
        import sys
        exc = sys.exc_info()[1]
        if isinstance(exc, (ConnectionError, TimeoutError)):
            logger.debug("review: %s went away (%s)", client_address[0], exc)
        else:
            logger.error("review: a request from %s failed", client_address[0], exc_info=True)

    def start_in_thread(self):
        """Serve in a daemon thread (tests, benchmarks); returns the thread."""
        thread = threading.Thread(target=self.serve_forever, name="latref-review", daemon=True)
        thread.start()
        return thread


def _is_wildcard(host):
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False


def _allowed_hosts(host, port):
    """The Host headers this server answers: its own address (and localhost for the loopback); any
    for a wildcard bind, where the token alone tells the owner's requests (the Origin must still
    be the Host)."""
    if _is_wildcard(host):
        return None
    names = {host}
    try:
        if ipaddress.ip_address(host).is_loopback:
            names |= {"127.0.0.1", "localhost", "[::1]"}
    except ValueError:
        if host == "localhost":
            names |= {"127.0.0.1"}
    out = set()
    for n in names:
        if ":" in n and not n.startswith("["):
            n = "[%s]" % n
        out.add("%s:%d" % (n.lower(), port))
    return out


class Handler(BaseHTTPRequestHandler):
    server_version = "latref-review"
    sys_version = ""
    protocol_version = "HTTP/1.1"

    def log_message(self, fmt, *args):          # not stderr: the terminal keeps the URL and the errors
        logger.debug("%s %s", self.address_string(), fmt % args)

    # -- entry points ------------------------------------------------------------------------
    def do_GET(self):
        self._serve("GET")

    def do_POST(self):
        self._serve("POST")

    def do_HEAD(self):
        self._send_json(HTTPStatus.METHOD_NOT_ALLOWED, {"error": "HEAD is not served"})

    def do_OPTIONS(self):                           # a cross-origin preflight: never allowed
        self._send_json(HTTPStatus.FORBIDDEN, {"error": "refused: cross-origin requests are not served"})

    def send_error(self, code, message=None, explain=None):
        """http.server's own errors (a bad request line, an unknown method) as JSON too."""
        self.close_connection = True
        try:
            self._send_json(code, {"error": message or HTTPStatus(code).phrase})
        except (ValueError, OSError):
            pass

    def _serve(self, method):
        try:
            url = urlsplit(self.path)
            self._check_origin(method)
            self._check_token(url)
            parts = [p for p in url.path.split("/") if p]
            if method == "GET":
                self._get(parts)
            else:
                self._post(parts)
        except Refused as exc:
            self._send_json(exc.status, {"error": str(exc)})
        except LatrefError as exc:
            self._send_json(HTTPStatus.CONFLICT, {"error": str(exc)})
        except (BrokenPipeError, ConnectionResetError):
            pass                                    # the page went away mid-answer
        except Exception as exc:                    # a bug: logged here with its traceback, one line there
            logger.exception("review: %s %s failed", method, self.path.split("?")[0])
            self._send_json(HTTPStatus.INTERNAL_SERVER_ERROR,
                            {"error": "the review server failed on this request (%s: %s); see its terminal"
                                      % (type(exc).__name__, exc)})

    # -- who may ask -------------------------------------------------------------------------
    def _check_origin(self, method):
        host = (self.headers.get("Host") or "").strip().lower()
        allowed = self.server.allowed_hosts
        if not host or (allowed is not None and host not in allowed):
            raise Refused(HTTPStatus.FORBIDDEN, "refused: Host %r is not this review server" % host)
        origin = self.headers.get("Origin")
        if origin is not None and origin.rstrip("/").lower() != "http://" + host:
            raise Refused(HTTPStatus.FORBIDDEN, "refused: a request from another origin (%s)" % origin)
        site = self.headers.get("Sec-Fetch-Site")
        if site is not None and site not in ("same-origin", "none"):
            raise Refused(HTTPStatus.FORBIDDEN, "refused: a %s request" % site)
        if method == "POST":
            kind = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
            if kind != "application/json":
                raise Refused(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "refused: a change must be sent as JSON")

    def _check_token(self, url):
        given = self.headers.get("X-Latref-Token") or (parse_qs(url.query).get("t") or [""])[0]
        if not hmac.compare_digest(given.encode("utf-8", "replace"), self.server.token.encode()):
            raise Refused(HTTPStatus.FORBIDDEN, "refused: this review needs the token of the URL that "
                                                "`latref review` printed")

    # -- what is served ----------------------------------------------------------------------
    def _review(self, key):
        try:
            return self.server.reviews[int(key)]
        except (ValueError, IndexError):
            raise Refused(HTTPStatus.NOT_FOUND, "no tub %r in this review" % key)

    def _get(self, parts):
        if not parts:                               # the page, its assets' URLs carrying the token
            page = (STATIC / "index.html").read_text().replace("__TOKEN__", self.server.token)
            return self._send(HTTPStatus.OK, page.encode(), STATIC_TYPES[".html"])
        if parts[0] == "static" and len(parts) == 2:
            name = parts[1]
            if name in {p.name for p in STATIC.iterdir()}:      # only the files that are there, by name
                return self._send_file(STATIC / name)
        elif parts[0] == "api" and parts[1:] == ["tubs"]:
            return self._send_json(HTTPStatus.OK, {"tubs": [{"id": k, "name": r.path.name, "path": str(r.path)}
                                                            for k, r in enumerate(self.server.reviews)]})
        elif parts[0] == "api" and len(parts) == 4 and parts[1] == "tub" and parts[3] == "overview":
            # the same for the server's life, and its URL carries this server's token: cached by the browser
            return self._send(HTTPStatus.OK, self._review(parts[2]).overview_json(), "application/json", cache=True)
        elif parts[0] == "api" and len(parts) == 4 and parts[1] == "tub" and parts[3] == "state":
            return self._send_json(HTTPStatus.OK, self._review(parts[2]).state())
        elif parts[0] == "img" and len(parts) == 3:
            return self._send_image(self._review(parts[1]), parts[2])
        raise Refused(HTTPStatus.NOT_FOUND, "nothing at %s" % ("/" + "/".join(parts)))

    def _post(self, parts):
        if not (len(parts) == 4 and parts[0] == "api" and parts[1] == "tub"):
            raise Refused(HTTPStatus.NOT_FOUND, "nothing to change at %s" % ("/" + "/".join(parts)))
        review, action, body = self._review(parts[2]), parts[3], self._body()
        try:
            if action == "decide":
                out = review.decide(body["event"], body["action"])
            elif action == "undo":
                out = review.undo()
            elif action == "edges":
                out = review.edges(body["event"], body["first"], body["last"])
            elif action == "add":
                out = review.add(body["first"], body["last"])
            else:
                raise Refused(HTTPStatus.NOT_FOUND, "no action %r" % action)
        except (KeyError, TypeError, ValueError) as exc:
            raise Refused(HTTPStatus.BAD_REQUEST, "a %s request needs %s" % (action, exc))
        self._send_json(HTTPStatus.OK, out)

    def _body(self):
        try:
            length = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            raise Refused(HTTPStatus.BAD_REQUEST, "a bad Content-Length")
        if length > MAX_BODY:
            raise Refused(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, "a change is a few bytes of JSON, not %d" % length)
        try:
            body = json.loads(self.rfile.read(length).decode("utf-8") or "{}")
        except (ValueError, UnicodeDecodeError):
            raise Refused(HTTPStatus.BAD_REQUEST, "the request is not JSON")
        if not isinstance(body, dict):
            raise Refused(HTTPStatus.BAD_REQUEST, "the request is not a JSON object")
        return body

    def _send_image(self, review, key):
        try:
            position = review._positions[int(key)]
        except (ValueError, KeyError):
            raise Refused(HTTPStatus.NOT_FOUND, "%s has no record %r" % (review.path.name, key))
        image = review.index.images[position]
        kind = IMAGE_TYPES.get(Path(image).suffix.lower()) if image else None
        if kind is None:
            raise Refused(HTTPStatus.NOT_FOUND, "record %s of %s has no image" % (key, review.path.name))
        try:
            data = Path(image).read_bytes()
        except OSError as exc:
            raise Refused(HTTPStatus.NOT_FOUND, "the image of record %s is unreadable (%s)"
                                                % (key, exc.strerror or exc))
        self._send(HTTPStatus.OK, data, kind, cache=True)

    # -- answers -----------------------------------------------------------------------------
    def _send_file(self, path):
        self._send(HTTPStatus.OK, path.read_bytes(), STATIC_TYPES.get(path.suffix, "application/octet-stream"))

    def _send_json(self, status, payload):
        self._send(status, json.dumps(payload, separators=(",", ":")).encode(), "application/json")

    def _send(self, status, data, kind, cache=False):
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "private, max-age=3600" if cache else "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")        # the token stays in this page
        self.send_header("Content-Security-Policy", "default-src 'self'; img-src 'self' data: blob:; "
                                                    "frame-ancestors 'none'")
        self.end_headers()
        self.wfile.write(data)

"""`latref review`: decide on the flagged events of scored tubs in the browser (local web app)."""
import sys

from donkey_latref.cli.checks import non_negative_int


def cmd_review(args):
    import logging
    import webbrowser
    from donkey_latref.offline.review.decisions import TubReview
    from donkey_latref.offline.review.server import ReviewServer
    from donkey_latref.offline.tubs import unique_tubs
    from donkey_latref.sidecar import LEDGER_JSON
    reviews = [TubReview(path, args.workdir) for path in unique_tubs(args.tubs)]
    server = ReviewServer(reviews, host=args.host or "127.0.0.1", port=args.port)
    for r in reviews:
        print("%s: %d event(s) to review; decisions go to %s and the manifest, labels to %s"
              % (r.path.name, len(r.detected), r.sidecar / LEDGER_JSON, r.events_path))
    print("review at %s  (Ctrl-C stops it)" % server.url)
    if server.allowed_hosts is None:
        print("  from another machine: the same URL with this machine's address in place of 127.0.0.1")
    sys.stdout.flush()
    if not args.no_browser:
        logging.getLogger(__name__).debug("opening %s", server.url)
        webbrowser.open(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("review stopped")
    finally:
        server.server_close()
    return 0


def register(subparsers):
    p = subparsers.add_parser("review", help="look at what was flagged and decide in the browser: keep, delete, "
                                             "fix the edges, add what was missed")
    p.add_argument("tubs", nargs="+", metavar="TUB", help="scored tubs (latref clean / score ran on them)")
    p.add_argument("--port", type=non_negative_int, default=8890, help="port to serve on (default 8890; 0 = any free)")
    p.add_argument("--host", default=None,
                   help="address to listen on (default 127.0.0.1, this machine only); the printed URL's token "
                        "is required for every request")
    p.add_argument("--no-browser", action="store_true", help="print the URL, do not open a browser")
    p.add_argument("--workdir", default=None, help="where latref's files are for read-only tubs (as given to clean)")
    p.set_defaults(handler=cmd_review)

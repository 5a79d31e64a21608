"""`latref review`: look at what was flagged, one event at a time, and decide in the browser.

``decisions`` holds a tub's events and turns the owner's decisions into soft-deletions and keeps
through the ledger's rules; ``server`` is the local web app (standard library only) that serves
the page in ``static/`` and the tub's own images; ``reasons`` says in words why an event was flagged.
"""

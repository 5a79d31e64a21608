"""Why an event was flagged, in words an owner reads: the deciding signal's name -> a phrase.

The signal names come from the detector (``summary.json`` ``flagged_by.spans``; a short-window
decision is written ``name@window``). A name this table does not know reads "decided by NAME",
so a new signal never breaks the review or the report.
"""

WORDS = {
    "pcc": "the autoencoder cannot rebuild these frames (the view is unlike the rest of the drive)",
    "sharpness": "the picture is blurred (film, haze or dirt on the lens)",
    "brightness": "the picture is far darker or brighter than the drive",
    "static": "a static pattern stays on the lens while the car moves",
    "spots": "round static spots sit on the lens (drops)",
    "lens": "the picture is blurred and a static pattern stays on the lens, together (film or drops)",
    "warmth": "the colours are off (warmer or colder than the drive)",
    "tint": "the colours are off (a tint over the picture)",
    "frozen": "frames repeat: the camera sends one image again and again",
    "unwritten": "part of the frame was never written: rows without any sensor noise (a truncated or short frame)",
    "hunting": "the picture's brightness swings up and down, by a factor of 1.65 or more, three times within a second (exposure or gain hunting)",
    "stuck": "the view does not move while the car is driven forward (a crash from its impact on, or the car held or lifted)",
    "reversing": "the car reverses (backing out of a crash?)",
    "not_driving": "the throttle is about zero: the car stands, is carried or sits on a desk",
    "stopped": "the car seems to stand still while it is driven",
    "motion": "the picture moves unlike the rest of the drive",
    "owner": "marked by the owner in the review",
}


def signal_words(signal):
    """The phrase for one signal name ("pcc", "pcc@20", "frozen"...); a generic one when unknown."""
    if not signal:
        return "flagged by the detector"
    name = str(signal).split("@")[0]
    return WORDS.get(name, "decided by %s" % signal)


def reason_text(signal, seconds=None, frames=None):
    """"frames repeat while the car is driven, for 4.2 s (84 frames)"."""
    text = signal_words(signal)
    if seconds is not None and frames is not None:
        text += ", for %.1f s (%d frame%s)" % (seconds, frames, "" if frames == 1 else "s")
    elif frames is not None:
        text += ", %d frame%s" % (frames, "" if frames == 1 else "s")
    return text

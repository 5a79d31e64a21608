"""File-system rules shared by the car's commands and the training machine's. Python 3.6-safe."""
import os
import stat


def is_writable(path) -> bool:
    """Writable for us *and* meant to be: a folder without write bits (like ../shared/tubs) is
    read-only even for root, who passes every ``os.access`` test."""
    try:
        mode = os.stat(str(path)).st_mode
    except OSError:
        return False
    return os.access(str(path), os.W_OK) and bool(mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))

"""The package's import map: every import between rooms goes one way, nothing imports by path, and
no two modules share a file name.

    ground (errors, fsutil, runs) <- contract (the frame contract, the file formats) <- onboard (and
    the car templates) <- offline <- evaluation <- cli

A room may import its own modules and those of the rooms before it; imports inside functions count.
"""
import ast
from collections import Counter
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "donkey_latref"
ROOMS = ("ground", "contract", "onboard", "offline", "evaluation", "cli")
GROUND = {"donkey_latref", "donkey_latref.errors", "donkey_latref.fsutil", "donkey_latref.runs"}
#: sub-packages and the room they are; a module directly in the package that is not ground is a contract
PACKAGE_ROOMS = {"onboard": "onboard", "templates": "onboard", "offline": "offline", "evaluation": "evaluation",
                 "cli": "cli", "__main__": "cli"}


def module_name(path, package=PACKAGE):
    parts = ("donkey_latref",) + path.relative_to(package).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def room(module):
    if module in GROUND:
        return "ground"
    return PACKAGE_ROOMS.get(module.split(".")[1], "contract")


def imports(path, modules, package=PACKAGE):
    """The package modules ``path`` imports, resolved to modules (``from pkg import mod`` is pkg.mod)."""
    me = module_name(path, package)
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:                                      # relative: from the importing package
                anchor = me.split(".")[:len(me.split(".")) - node.level + (path.name == "__init__.py")]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                sub = "%s.%s" % (base, alias.name)
                found.add(sub if sub in modules else base)
    return {m for m in found if m == "donkey_latref" or m.startswith("donkey_latref.")}


def violations(package=PACKAGE):
    files = sorted(package.rglob("*.py"))
    modules = {module_name(f, package) for f in files}
    out = []
    for f in files:
        mine = room(module_name(f, package))
        for target in sorted(imports(f, modules, package)):
            if ROOMS.index(room(target)) > ROOMS.index(mine):
                out.append("%s (%s) imports %s (%s)" % (module_name(f, package), mine, target, room(target)))
    return out


def path_hacks(package=PACKAGE):
    """Modules that edit sys.path or load a module from a file path."""
    out = []
    for f in sorted(package.rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Attribute) and node.attr == "path" and getattr(node.value, "id", "") == "sys":
                out.append("%s:%d sys.path" % (f.relative_to(package), node.lineno))
            if isinstance(node, ast.Attribute) and node.attr in ("spec_from_file_location", "addsitedir"):
                out.append("%s:%d %s" % (f.relative_to(package), node.lineno, node.attr))
    return out


def shared_names(package=PACKAGE):
    names = Counter(f.name for f in package.rglob("*.py") if f.name != "__init__.py")
    return sorted(n for n, c in names.items() if c > 1)


def test_every_import_between_rooms_goes_one_way():
    assert violations() == []


def test_no_module_imports_another_by_path():
    assert path_hacks() == []


def test_no_two_modules_share_a_file_name():
    assert shared_names() == []


def test_the_map_sees_a_planted_backward_import(tmp_path):
    """The checks above can fail: a copy of the package with an onboard module that imports offline,
    one that edits sys.path and a second detector.py is caught by each."""
    import shutil
    copy = tmp_path / "donkey_latref"
    shutil.copytree(str(PACKAGE), str(copy), ignore=shutil.ignore_patterns("__pycache__"))
    assert violations(copy) == [] and path_hacks(copy) == [] and shared_names(copy) == []
    guard = copy / "onboard" / "guard.py"
    guard.write_text(guard.read_text() + "\n\ndef _late():\n    from donkey_latref.offline import pipeline\n"
                     "    import sys\n    sys.path.insert(0, '.')\n")
    assert violations(copy) == ["donkey_latref.onboard.guard (onboard) imports donkey_latref.offline.pipeline "
                                "(offline)"]
    assert path_hacks(copy) == ["onboard/guard.py:%d sys.path" % (len(guard.read_text().splitlines()))]
    (copy / "evaluation" / "detector.py").write_text("")
    assert shared_names(copy) == ["detector.py"]

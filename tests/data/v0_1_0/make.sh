#!/bin/bash
# Make tests/data/v0_1_0/ with donkey-latref 0.1.0 (PYTHONPATH pointing at that checkout); run in an empty folder.
set -e
latref sim record --out tub --frames 120 --seed 3 --width 40 --height 30 --corruption mixed --ratio 0.1
python - <<'PY'                         # the owner soft-deletes record 5 (donkey ui's way: the Tub API)
import contextlib, io
with contextlib.redirect_stdout(io.StringIO()):
    from donkeycar.parts.tub_v2 import Tub
t = Tub("tub"); t.delete_records(5); t.close()
PY
cp tub/manifest.json manifest_before_apply.json
latref clean tub --apply --steps 50 --threads 1 --size 16 --latent 8 --quiet
latref export tub/latref/model --out detector.onnx
python - <<'PY'                         # an apply of other flags, killed between the manifest and the ledger
import shutil
from pathlib import Path
from donkey_latref.offline import ledger
from donkey_latref.offline.tubs import open_tub, sidecar_dir
shutil.copytree("tub", "cut")
real, writes = ledger.atomic_write_text, []
def write(path, text):
    if Path(path).name == "ledger.json":
        writes.append(path)
        if len(writes) == 2:
            raise KeyboardInterrupt
    return real(path, text)
ledger.atomic_write_text = write
try:
    ledger.apply_tags(open_tub("cut"), sidecar_dir("cut"), [20, 21, 22, 90, 91])
except KeyboardInterrupt:
    pass
PY
mkdir -p interrupted && cp cut/manifest.json cut/latref/ledger.json interrupted/
rm -rf cut tub/latref/cache tub/latref/model tub/latref/.ledger.lock
find tub/images -name '*.jpg' | while read f; do i=$(basename "$f" | cut -d_ -f1); [ "$i" -lt 12 ] || rm "$f"; done

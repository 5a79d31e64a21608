"""The decision's and the fit's default numbers, each defined here once.

The offline config (``offline/thresholds.DecisionConfig``, ``offline/training.TrainConfig``), the
car part and its rules (``onboard``), the CLI's help and the car's config template read them from
here. Plain numbers and names: Python 3.6-safe, and free to import where `latref --help` runs.
docs/method.md says why each one is what it is.
"""

#: frames in the median filter of the decision, offline (centred) and on the car (trailing): the
#: paper's 5 s at 20 Hz
WINDOW = 100
#: the paper's rule: flag below median(smoothed PCC) - MARGIN
MARGIN = 0.05
#: the robust rule's z: flag more than Z robust sigmas off the tub's median
Z = 4.0
#: the z the PCC must cross in the fused decision (a rare clean scene also reconstructs badly)
PCC_Z = 7.0
#: how the PCC weighs pixels: "changing", each as much as it changes over the training frames (its
#: standard deviation: pixels that never change, a hood or a fisheye's corners, weigh nothing); "all",
#: every pixel the same (the paper's eq. 8, ``--paper``)
PCC_PIXELS = "changing"
PCC_PIXEL_CHOICES = ("changing", "all")
#: the z the mean-colour signals (warmth, tint) must cross
COLOUR_Z = 5.0
#: the z the round static spots (drops on the lens) must cross
SPOTS_Z = 4.0
#: the z the lens signals' summed evidence (sharpness, static and spots together) must cross where
#: none of them alone does; 0 = off
LENS_Z = 6.0
#: frames in the fused decision's second, 1-second median (short crashes); 0 = off
SHORT_WINDOW = 20
#: flagged runs grow to their stretch's edges, never within this z of normal (0 = off) ...
EXTEND_Z = 2.5
#: ... read off medians over this many frames
EXTEND_WINDOW = 40
#: the fused decision's signals, by default (docs/method.md: what each one catches)
FUSED_SIGNALS = ("pcc", "sharpness", "static", "spots")
#: every signal the fused decision can take (brightness and the mean colour are opt-in)
ALL_SIGNALS = ("pcc", "sharpness", "brightness", "static", "warmth", "tint", "spots")

#: the fit: updates of the CAE whatever the tub's length, frames per update, Adam's learning rate
STEPS = 2000
BATCH_SIZE = 32
LR = 1e-3

#: the weights `latref export` writes by default: the two fully connected layers in int8 (8 MB of the
#: model's 8.4, read once a frame) keep the car's part within its 1.0 ms / 2x targets on a CPU; the
#: PCC moves by up to about 1e-3 and no live tag changed (docs/car.md). "float32" keeps every weight as
#: trained (a car whose GPU runs the model).
EXPORT_WEIGHTS = "int8"
WEIGHTS = ("int8", "float32")

"""Primitives of the parallel-jaw gripper (``panda/arm``) where the shared ones do not fit it.

The Panda's two-finger gripper (``models/parallel_gripper.xml``, hand kind ``parallel``) runs the
shared grasp, naive grasp, transport, place, release and explore unchanged: they read the fingers
from the hand state and the embodiment, and the gripper's one preshape, ``pinch``, is what the
grasps close with.  Only the slide names a preshape the gripper lacks (the chapter's hook): here
it presses the object with the closed fingers (pinch, aperture 0, the two faces together as one
flat paddle), under the same force-band law (Eq. 3.6, :class:`~services.executor.primitives.basic.Slide`).

Unscrew does not exist on this embodiment: it turns a cap between opposed fingertips with a
wrist roll while the fingers follow the thread (Sec. 3.3.6), which needs a hand kind with
fingertip pads that roll over the cap (``barrett`` or ``sdh2``); the vocabulary reports it under
``skipped`` (``services.executor.vocabulary``).
"""

from __future__ import annotations

import dataclasses

from services.executor.primitive import param
from services.executor.primitives.basic import Slide, SlideParams


@dataclasses.dataclass(frozen=True)
class GripperSlideParams(SlideParams):
    """The slide's parameters (Sec. 3.3.5) with the gripper's only preshape."""
    preshape: str = param("pinch", choices=("pinch",),
                          doc="hand preshape held while sliding: the gripper's only one (it has no hook)")
    aperture: float = param(0.0, lo=0.0, hi=1.0,
                            doc="aperture of the pinch: 0 = the fingers closed together, one flat paddle")


class GripperSlide(Slide):
    """Press an object on its surface and slide it to a target (Eq. 3.6) with the closed gripper.

    The law of :class:`~services.executor.primitives.basic.Slide`; the fingers closed in the pinch
    (the parallel gripper has no hook preshape).
    """

    name = "slide"
    implementation = "slide_force_band_gripper"
    Params = GripperSlideParams
    hand_kinds = ("parallel",)


#: what this module offers the vocabulary (services.executor.vocabulary)
PRIMITIVES = (GripperSlide,)

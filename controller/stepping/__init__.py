"""The stepping strategy: when the ankle, hip and arms cannot stop the robot, take a step.

The paper names stepping as its future work; this is ours, in the same spirit (the capture
point decides, the joints are position controlled, the robot has encoders and an IMU). One
concept a module:

* :mod:`~controller.stepping.trigger`: **when**, the estimated CP looked ahead on its rate
  leaving the 0-step capture region (the support polygon grown by the hip and arm flywheel
  margins);
* :mod:`~controller.stepping.swing`: **where and how**, a planned swing to where the LIPM puts
  the CP at touch-down, legs from the IK (:mod:`~controller.stepping.ik`) seen from the
  estimated pelvis;
* :mod:`~controller.stepping.keyframes`: or a keyframed motion of pelvis and feet, blended by
  how far the CP will run;
* :mod:`~controller.stepping.landing`: **after**, the pelvis brought over the new stance and,
  optionally, balanced there by the legs;
* :mod:`~controller.stepping.stepper`: the :class:`Stepper` that sequences them, one step
  (:class:`~controller.stepping.step.Step`) at a time, in :class:`Phase` order.

The estimator holds its frame by the stance foot during the swing and re-anchors the landed
foot once its sole is down flat (:attr:`Stepper.unanchored_foot`).
"""

from controller.stepping.ik import LegIK
from controller.stepping.motion import axis_rotation, min_jerk, ramp
from controller.stepping.step import Phase, Step, StepPlan
from controller.stepping.stepper import Stepper

__all__ = ["LegIK", "Phase", "Step", "StepPlan", "Stepper", "axis_rotation", "min_jerk", "ramp"]

"""bin_picking: empty a basket of unknown objects from point clouds alone.

Sub-packages (each a pure numpy/scipy core plus one thin rclpy node):
``haf_grasping``, ``locomo_grasping``, ``basket_detector``, ``executive``, ``robot_driver``.
This top-level package holds what they share: transforms, grasp types, hand geometry,
settings, message conversions and the ``bin-picking`` command line.

Conventions used everywhere:
- SI units (metres, radians, seconds, newtons); right-handed frames; world z up, origin at
  the arm base.
- Grasp frame: origin at the tool centre point (TCP, midway between the finger pads),
  +z = approach direction (the hand moves along +z towards the object), +y = closing
  direction (the fingers move along +-y towards each other), +x = y x z.
"""

__version__ = '0.1.0'

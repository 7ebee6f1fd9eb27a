//! Geometry between image space and the robot frame.
//!
//! Conventions (see `ARCHITECTURE.md`): normalized image coordinates are
//! (x, y) in [0,1]^2, x right, y down; pixel (u, v) = ((W-1)x, (H-1)y).
//! Camera frame is OpenCV (x right, y down, z forward); robot frame is
//! right-handed, metres, z up, origin at `base_link`.

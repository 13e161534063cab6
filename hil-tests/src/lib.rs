//! HIL

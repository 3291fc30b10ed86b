//! The water between the modems (in progress).

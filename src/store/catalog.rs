//! The catalog: one row per input file with its hash, layout, run fields, channels, status.

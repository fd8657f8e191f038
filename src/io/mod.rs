//! Files in and out: scans and their labels ([`scan`]), NumPy arrays ([`npy`]), label and array
//! outputs ([`output`]), the rules every read and write follows ([`fsutil`]: bounded reads, atomic
//! writes, never over an input) and batches of many scans ([`batch`]).

pub mod batch;
pub mod fsutil;
pub mod npy;
pub mod output;
pub mod scan;
pub mod tune_file;

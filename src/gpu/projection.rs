//! GPU twin of the projection stage (in progress).

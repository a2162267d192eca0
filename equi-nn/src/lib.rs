//! equi-nn: equivariant burn modules (field types, R2Conv, pointwise layers, pooling, encoders,
//! Frame Averaging). Nothing is built here yet: the layers arrive with the equi-nn issues, on top
//! of the bases of `equi-core`.

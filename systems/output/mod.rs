//! Outputs: recorded tables, CSV and JSON files written atomically, PNG charts, VTK files.

pub mod atomic;
pub mod cycles;
pub mod earlier_run;
pub mod figures;
pub mod microstructure;
pub mod plot;
pub mod recorders;
pub mod report;
pub mod vtk;

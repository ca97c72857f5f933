//! Export: turns a trained run into a firmware blob (prune, calibrate activation ranges,
//! quantize, serialize with a CRC) and inspects or verifies blobs.
//!
//! The blob schema itself lives in `firmware-core` so that the firmware and this tool share
//! one definition; this crate only produces and checks blobs. Its pipeline is built once the
//! float model and the integer core exist (see the project's issues); until then the crate
//! only fixes the dependency direction of the workspace (DESIGN.md section 2).

//! What the integration tests share.

use std::path::{Path, PathBuf};

/// The real Kinect frame the repository keeps (PCL's test data: a laptop and a box on a carpet;
/// source and licence in its directory's README).
pub fn real_frame() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("services/processes/sensor/tests/data/real/frame_20121214T142255.814212.pcd")
}

//! PLY point clouds as Open3D and RealSense export them, through ply-rs-bw: a `vertex` element
//! with `x y z` (`float` or `double`) and `red green blue` (`uchar`), any other properties
//! (normals, alpha, ...) skipped, `ascii`, `binary_little_endian` or `binary_big_endian`.
//! Elements after `vertex` (faces) are not read.
//!
//! PLY has no image structure: a cloud is unorganized (`count x 1`) unless its header carries
//! jumble's comments `comment width W` and `comment height H` (`W * H` = the vertex count,
//! row-major), which make it organized. The points are taken as camera-frame (z forward, y
//! down), as both exporters write a camera's cloud; a vertex at the origin (RealSense's "no
//! depth") or with a NaN is an invalid return, as for PCD.

use super::reader::DecodedCloud;
use super::{PcdProblem, check_dimensions};
use jumble_types::PointXYZRGB;
use jumble_types::messages::MAX_CLOUD_POINTS;
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    ElementDef, Header, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType,
};

/// One vertex as jumble reads it.
#[derive(Default)]
struct Vertex {
    xyz: [f32; 3],
    rgb: [u8; 3],
}

impl Vertex {
    fn set_coordinate(&mut self, name: &str, value: f32) -> PropertyAccessResult {
        match name {
            "x" => self.xyz[0] = value,
            "y" => self.xyz[1] = value,
            "z" => self.xyz[2] = value,
            _ => return PropertyAccessResult::Ignored,
        }
        PropertyAccessResult::Set
    }
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex::default()
    }

    fn set_float(&mut self, name: &str, value: f32) -> PropertyAccessResult {
        self.set_coordinate(name, value)
    }

    fn set_double(&mut self, name: &str, value: f64) -> PropertyAccessResult {
        self.set_coordinate(name, value as f32)
    }

    fn set_uchar(&mut self, name: &str, value: u8) -> PropertyAccessResult {
        match name {
            "red" => self.rgb[0] = value,
            "green" => self.rgb[1] = value,
            "blue" => self.rgb[2] = value,
            _ => return PropertyAccessResult::Ignored,
        }
        PropertyAccessResult::Set
    }
}

/// The cloud in a PLY file's bytes; the header is checked (the vertex properties, the counts,
/// the image size) before any vertex is read.
pub(super) fn decode_ply(bytes: &[u8]) -> Result<DecodedCloud, PcdProblem> {
    let parser = Parser::<Vertex>::new();
    let mut reader = Reader::new(bytes);
    let header = parser
        .read_header(&mut reader)
        .map_err(|e| PcdProblem::Header(format!("PLY: {e}")))?;
    let vertex = header
        .elements
        .get("vertex")
        .ok_or_else(|| PcdProblem::Header("PLY: no `vertex` element".to_string()))?;
    check_vertex_properties(vertex)?;
    let (width, height) = image_size(&header, vertex.count)?;
    let mut points = Vec::new();
    // Every entry takes at least a byte of data (ascii: a value and a separator), so a count
    // beyond the bytes that follow the header is a lie: refused before the parser reserves
    // room for it.
    let data_bytes = bytes.len().saturating_sub(header_bytes(bytes));
    let mut declared = 0usize;
    for def in header.elements.values() {
        if def.count > MAX_CLOUD_POINTS {
            return Err(PcdProblem::Header(format!(
                "PLY: element `{}` has {} entries, more than {MAX_CLOUD_POINTS}",
                def.name, def.count
            )));
        }
        declared += def.count;
        if declared > data_bytes {
            return Err(PcdProblem::Header(format!(
                "PLY: element `{}` declares {} entries, but only {data_bytes} bytes of data \
                 follow the header",
                def.name, def.count
            )));
        }
        let elements = parser
            .read_payload_for_element(&mut reader, def, &header)
            .map_err(|e| PcdProblem::Data {
                index: 0,
                reason: format!("PLY element `{}`: {e}", def.name),
            })?;
        if def.name == "vertex" {
            points = elements.iter().map(point_of).collect();
            break;
        }
    }
    Ok(DecodedCloud {
        width,
        height,
        points,
        labels: None,
    })
}

/// Bytes of the header: up to and including the line `end_header`.
fn header_bytes(bytes: &[u8]) -> usize {
    const END: &[u8] = b"end_header";
    bytes
        .windows(END.len())
        .position(|w| w == END)
        .map_or(0, |at| {
            let after = at + END.len();
            bytes[after..]
                .iter()
                .position(|&b| b == b'\n')
                .map_or(bytes.len(), |i| after + i + 1)
        })
}

fn point_of(v: &Vertex) -> PointXYZRGB {
    let [x, y, z] = v.xyz;
    if x == 0.0 && y == 0.0 && z == 0.0 {
        return PointXYZRGB::INVALID;
    }
    PointXYZRGB {
        x,
        y,
        z,
        rgba: [v.rgb[0], v.rgb[1], v.rgb[2], 255],
    }
}

fn check_vertex_properties(vertex: &ElementDef) -> Result<(), PcdProblem> {
    let wanted = [
        (
            "x",
            &[ScalarType::Float, ScalarType::Double][..],
            "float or double",
        ),
        (
            "y",
            &[ScalarType::Float, ScalarType::Double],
            "float or double",
        ),
        (
            "z",
            &[ScalarType::Float, ScalarType::Double],
            "float or double",
        ),
        ("red", &[ScalarType::UChar], "uchar"),
        ("green", &[ScalarType::UChar], "uchar"),
        ("blue", &[ScalarType::UChar], "uchar"),
    ];
    for (name, allowed, want) in wanted {
        let problem = |reason: String| PcdProblem::Field {
            field: name.to_string(),
            reason,
        };
        match vertex.properties.get(name).map(|p| &p.data_type) {
            None => return Err(problem("missing from the PLY `vertex` element".to_string())),
            Some(PropertyType::Scalar(t)) if allowed.contains(t) => {}
            Some(other) => return Err(problem(format!("PLY type {other:?} (want {want})"))),
        }
    }
    Ok(())
}

/// `(width, height)`: from the `width` / `height` comments when both are there, else the
/// unorganized `count x 1`.
fn image_size(header: &Header, count: usize) -> Result<(u32, u32), PcdProblem> {
    let comment = |key: &str| -> Result<Option<u64>, PcdProblem> {
        let mut found = None;
        for c in &header.comments {
            let mut tokens = c.split_ascii_whitespace();
            if tokens.next() == Some(key) {
                let value = tokens.next().and_then(|t| t.parse::<u64>().ok());
                found = Some(value.ok_or_else(|| {
                    PcdProblem::Header(format!("PLY comment `{c}`: want `{key} N`"))
                })?);
            }
        }
        Ok(found)
    };
    let count = count as u64;
    let (width, height) = match (comment("width")?, comment("height")?) {
        (Some(w), Some(h)) => (w, h),
        _ => (count, 1),
    };
    check_dimensions(width, height)?;
    if width * height != count {
        return Err(PcdProblem::PointCount {
            points: count,
            width,
            height,
        });
    }
    // Both fit in u32: check_dimensions bounds them by MAX_CLOUD_POINTS.
    Ok((width as u32, height as u32))
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::super::{MetaSource, ReplayDefaults, read_frame};

    /// Open3D's `write_point_cloud(..., write_ascii=True)`: doubles, colours, a face element
    /// after the vertices (a mesh export) that is not read.
    #[test]
    fn open3d_ascii_is_an_unorganized_cloud() {
        let (_dir, path) = temp_file("cloud.ply");
        let text = "ply\nformat ascii 1.0\ncomment Created by Open3D\nelement vertex 3\n\
                    property double x\nproperty double y\nproperty double z\n\
                    property double nx\nproperty double ny\nproperty double nz\n\
                    property uchar red\nproperty uchar green\nproperty uchar blue\n\
                    element face 1\nproperty list uchar int vertex_indices\nend_header\n\
                    0.1 -0.2 0.9 0 0 -1 255 0 0\n0 0 0 0 0 1 1 2 3\n-0.5 0.25 1.5 0 0 -1 7 8 9\n\
                    3 0 1 2\n";
        std::fs::write(&path, text).unwrap();
        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert!(!frame.is_organized());
        assert_eq!((frame.header.width, frame.header.height), (3, 1));
        // Three points are no plane: the fixed defaults.
        assert_eq!(frame.meta_source, MetaSource::Defaults);
        assert_eq!(frame.points[0].xyz(), [0.1, -0.2, 0.9]);
        assert_eq!(frame.points[0].rgba, [255, 0, 0, 255]);
        // RealSense's "no depth" vertex at the origin.
        assert!(!frame.points[1].is_valid());
        assert_eq!(frame.points[2].rgba, [7, 8, 9, 255]);
        assert!(frame.labels.is_none());
        let e = frame.require_organized().unwrap_err().to_string();
        assert!(e.contains("unorganized cloud (3 x 1)"), "{e}");
    }

    fn binary_ply(comments: &str, count: usize, vertices: usize) -> Vec<u8> {
        let mut bytes = format!(
            "ply\nformat binary_little_endian 1.0\n{comments}element vertex {count}\n\
             property float x\nproperty float y\nproperty float z\n\
             property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n\
             end_header\n"
        )
        .into_bytes();
        for i in 0..vertices {
            let f = i as f32;
            for v in [0.25 * f, -0.5 * f, 1.0 + 0.125 * f] {
                bytes.extend(v.to_le_bytes());
            }
            bytes.extend([i as u8, 2 * i as u8, 3 * i as u8, 128]);
        }
        bytes
    }

    #[test]
    fn binary_with_width_and_height_comments_is_organized() {
        let (_dir, path) = temp_file("organized.ply");
        let bytes = binary_ply("comment width 4\ncomment height 3\n", 12, 12);
        std::fs::write(&path, bytes).unwrap();
        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert!(frame.is_organized());
        assert_eq!((frame.header.width, frame.header.height), (4, 3));
        assert_eq!(frame.points[5].xyz(), [1.25, -2.5, 1.625]);
        // PLY's alpha is not jumble's: colours are opaque, as from PCD's `rgb`.
        assert_eq!(frame.points[5].rgba, [5, 10, 15, 255]);
    }

    #[test]
    fn bad_ply_files_are_errors_naming_the_file() {
        let (_dir, path) = temp_file("bad.ply");
        let full = binary_ply("", 12, 12);
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (b"ply\nformat ascii 1.0\n".to_vec(), "bad header: PLY"),
            (b"not a ply at all\n".to_vec(), "bad header: PLY"),
            (
                b"ply\nformat ascii 1.0\nelement face 0\nend_header\n".to_vec(),
                "PLY: no `vertex` element",
            ),
            (
                String::from_utf8(binary_ply("", 1, 0))
                    .unwrap()
                    .replace("property uchar red\n", "")
                    .into_bytes(),
                "field `red`: missing",
            ),
            (full[..full.len() - 5].to_vec(), "PLY element `vertex`"),
            (
                binary_ply("comment width 5\ncomment height 3\n", 12, 12),
                "header declares POINTS 12 but WIDTH x HEIGHT = 5 x 3",
            ),
            (
                binary_ply("comment width many\n", 12, 12),
                "PLY comment `width many`",
            ),
            (
                binary_ply("", 2_000_000, 0),
                "absurd dimensions 2000000 x 1",
            ),
        ];
        for (contents, want) in cases {
            let e = rejection(&path, &contents);
            assert!(e.starts_with(&path.display().to_string()), "{e}");
            assert!(e.contains(want), "want {want:?} in {e:?}");
        }
        let ascii_x_int = "ply\nformat ascii 1.0\nelement vertex 1\nproperty int x\n\
                           property float y\nproperty float z\nproperty uchar red\n\
                           property uchar green\nproperty uchar blue\nend_header\n1 0 1 0 0 0\n";
        let e = rejection(&path, ascii_x_int);
        assert!(
            e.contains("field `x`: PLY type Scalar(Int) (want float or double)"),
            "{e}"
        );
    }
}

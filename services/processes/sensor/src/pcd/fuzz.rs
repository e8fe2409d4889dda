//! Fuzzing of the PCD and PLY readers and the sidecar (proptest; `JUMBLE_FUZZ_CASES` raises the
//! case counts, see the README's "Fuzzing"). Valid files written by this module's writer are
//! mutated -- header lines replaced, deleted or repeated, bytes overwritten, the file cut short,
//! the LZF sizes changed -- and random bytes are read too. The property: a file is read or
//! refused with an error, never a panic; what is read is consistent (as many points and labels
//! as the dimensions say, a header the `camera/points` receiver accepts); and no allocation is
//! much larger than the file (a lying header must not make the reader reserve memory for data
//! the file does not hold).

use super::ply::decode_ply;
use super::reader::{DecodedCloud, decode_pcd};
use super::test_support::{meta, points};
use super::writer::{compress_pcd, encode_points};
use super::{
    PcdData, PcdProblem, ReplayDefaults, ReplayedFrame, check_dimensions, read_frame, sidecar_path,
    write_frame_as,
};
use jumble_types::fixtures::fuzz_config;
use jumble_types::{CameraFrame, PointXYZRGB};
use proptest::prelude::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The test binary's allocator: the system's, recording the largest single allocation made by
/// a thread while it measures (other threads and other tests are not counted).
struct Largest;

thread_local! {
    static MEASURING: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = MEASURING.try_with(|m| {
        if m.get() {
            let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
        }
    });
}

unsafe impl GlobalAlloc for Largest {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Largest = Largest;

/// `f()` and the largest single allocation it made.
fn largest_allocation<T>(f: impl FnOnce() -> T) -> (T, usize) {
    LARGEST.with(|l| l.set(0));
    MEASURING.with(|m| m.set(true));
    let out = f();
    MEASURING.with(|m| m.set(false));
    (out, LARGEST.with(Cell::get))
}

/// The most a reader may reserve for a file of `file_bytes`: the decoded points take 16 bytes
/// per point, a binary record is at least 12 bytes and an ascii one at least 6, LZF expands at
/// most 88 times; plus room for the small fixed buffers of the parsers.
fn allocation_limit(file_bytes: usize) -> usize {
    file_bytes * 200 + (256 << 10)
}

/// A small valid frame: its dimensions, points and labels.
#[derive(Clone, Debug)]
struct Frame {
    width: u32,
    height: u32,
    labelled: bool,
    data: Encoding,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Encoding {
    Ascii,
    Binary,
    Compressed,
}

fn frame() -> impl Strategy<Value = Frame> {
    (
        1u32..12,
        prop_oneof![Just(1u32), 2u32..8],
        any::<bool>(),
        prop_oneof![
            Just(Encoding::Ascii),
            Just(Encoding::Binary),
            Just(Encoding::Compressed)
        ],
    )
        .prop_map(|(width, height, labelled, data)| Frame {
            width,
            height,
            labelled,
            data,
        })
}

fn labels(n: usize) -> Vec<u16> {
    (0..n).map(|i| (i % 5) as u16).collect()
}

/// The PCD file of `frame`, as this module's writer writes it (ascii: the same fields as text).
fn encode(frame: &Frame) -> Vec<u8> {
    let n = (frame.width * frame.height) as usize;
    let header = meta(frame.width, frame.height);
    let pts = points(n);
    let lbl = labels(n);
    let lbl = frame.labelled.then_some(&lbl[..]);
    match frame.data {
        Encoding::Binary => encode_points(&header, &pts, lbl).expect("encodes"),
        Encoding::Compressed => compress_pcd(
            &encode_points(&header, &pts, lbl).expect("encodes"),
            n,
            frame.labelled,
        )
        .expect("compresses"),
        Encoding::Ascii => ascii(frame, &pts, lbl),
    }
}

fn ascii(frame: &Frame, pts: &[PointXYZRGB], labels: Option<&[u16]>) -> Vec<u8> {
    let (fields, size, kind, count) = if labels.is_some() {
        ("x y z rgb label", "4 4 4 4 2", "F F F U U", "1 1 1 1 1")
    } else {
        ("x y z rgb", "4 4 4 4", "F F F U", "1 1 1 1")
    };
    let n = pts.len();
    let mut text = format!(
        "# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {kind}\nCOUNT {count}\n\
         WIDTH {}\nHEIGHT {}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n",
        frame.width, frame.height
    );
    for (i, p) in pts.iter().enumerate() {
        let rgb = (u32::from(p.rgba[0]) << 16) | (u32::from(p.rgba[1]) << 8) | u32::from(p.rgba[2]);
        text.push_str(&format!("{} {} {} {rgb}", p.x, p.y, p.z));
        if let Some(l) = labels {
            text.push_str(&format!(" {}", l[i]));
        }
        text.push('\n');
    }
    text.into_bytes()
}

/// A structure-aware change of a PCD file.
#[derive(Clone, Debug)]
enum Edit {
    /// Replace value `token` of header line `line` (both wrapped) with `value`.
    HeaderValue {
        line: usize,
        token: usize,
        value: String,
    },
    /// Consistent `WIDTH`, `HEIGHT` and `POINTS` lines claiming a `w x h` cloud.
    Dimensions(u64, u64),
    /// Delete, or repeat, header line `line`.
    DeleteLine(usize),
    RepeatLine(usize),
    /// Replace the keyword of the `DATA` line.
    DataKind(String),
    /// Overwrite the byte at (wrapped) `offset` of the data section.
    DataByte(usize, u8),
    /// Overwrite one of the two LZF sizes (binary_compressed) with `value`.
    LzfSize(bool, u32),
    /// Cut the file after `len` bytes (wrapped).
    Truncate(usize),
    /// Insert bytes at (wrapped) `offset` of the data section.
    Insert(usize, Vec<u8>),
}

fn header_value() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("0".to_string()),
        Just("1".to_string()),
        Just("2".to_string()),
        Just("3".to_string()),
        Just("8".to_string()),
        Just("-1".to_string()),
        Just("1280".to_string()),
        Just("1024".to_string()),
        Just("100000".to_string()),
        Just("1310720".to_string()),
        Just("4294967296".to_string()),
        Just("18446744073709551615".to_string()),
        Just("99999999999999999999999".to_string()),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("1e30".to_string()),
        Just("F".to_string()),
        Just("U".to_string()),
        Just("I".to_string()),
        Just("x".to_string()),
        Just("rgba".to_string()),
        Just("label".to_string()),
        Just("_".to_string()),
        Just(String::new()),
        (0u64..5000).prop_map(|v| v.to_string()),
        proptest::collection::vec(proptest::sample::select(b"abxyz019_.".to_vec()), 0..6)
            .prop_map(|v| String::from_utf8(v).expect("ascii")),
    ]
}

fn dimension() -> impl Strategy<Value = u64> {
    prop_oneof![
        Just(0u64),
        Just(1),
        Just(2),
        Just(640),
        Just(1024),
        Just(1280),
        Just(1281),
        Just(1_310_720),
        Just(100_000),
        Just(1 << 32),
        Just(u64::MAX),
        1u64..20,
    ]
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        4 => (any::<usize>(), any::<usize>(), header_value()).prop_map(|(line, token, value)| {
            Edit::HeaderValue { line, token, value }
        }),
        2 => (dimension(), dimension()).prop_map(|(w, h)| Edit::Dimensions(w, h)),
        1 => any::<usize>().prop_map(Edit::DeleteLine),
        1 => any::<usize>().prop_map(Edit::RepeatLine),
        1 => prop_oneof![
            Just("ascii"),
            Just("binary"),
            Just("binary_compressed"),
            Just("BINARY"),
            Just("lzf"),
        ]
        .prop_map(|s| Edit::DataKind(s.to_string())),
        2 => (any::<usize>(), any::<u8>()).prop_map(|(o, v)| Edit::DataByte(o, v)),
        1 => (
            any::<bool>(),
            prop_oneof![Just(0u32), Just(1), Just(u32::MAX), 0u32..100_000, any::<u32>()]
        )
            .prop_map(|(first, v)| Edit::LzfSize(first, v)),
        1 => any::<usize>().prop_map(Edit::Truncate),
        1 => (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(o, b)| Edit::Insert(o, b)),
    ]
}

/// Header lines and data of a PCD file (split after the `DATA` line).
fn split(bytes: &[u8]) -> (Vec<String>, Vec<u8>) {
    let mut lines = Vec::new();
    let mut start = 0;
    while let Some(i) = bytes[start..].iter().position(|&b| b == b'\n') {
        let line = String::from_utf8_lossy(&bytes[start..start + i]).into_owned();
        start += i + 1;
        let is_data = line.starts_with("DATA");
        lines.push(line);
        if is_data {
            break;
        }
    }
    (lines, bytes[start..].to_vec())
}

fn join(lines: &[String], data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    for line in lines {
        out.extend_from_slice(line.as_bytes());
        out.push(b'\n');
    }
    out.extend_from_slice(data);
    out
}

fn apply(bytes: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    let (mut lines, mut data) = split(&bytes);
    let mut cut = None;
    for e in edits {
        let n_lines = lines.len().max(1);
        match e {
            Edit::HeaderValue { line, token, value } if !lines.is_empty() => {
                let l = &mut lines[line % n_lines];
                let mut tokens: Vec<String> =
                    l.split_ascii_whitespace().map(str::to_string).collect();
                if tokens.len() > 1 {
                    let k = 1 + token % (tokens.len() - 1);
                    tokens[k] = value.clone();
                } else {
                    tokens.push(value.clone());
                }
                *l = tokens.join(" ");
            }
            Edit::DeleteLine(line) if !lines.is_empty() => {
                lines.remove(line % n_lines);
            }
            Edit::RepeatLine(line) if !lines.is_empty() => {
                let l = lines[line % n_lines].clone();
                lines.insert(line % n_lines, l);
            }
            Edit::Dimensions(w, h) => {
                for l in lines.iter_mut() {
                    let key = l.split_ascii_whitespace().next().unwrap_or("").to_string();
                    match key.as_str() {
                        "WIDTH" => *l = format!("WIDTH {w}"),
                        "HEIGHT" => *l = format!("HEIGHT {h}"),
                        "POINTS" => *l = format!("POINTS {}", w.wrapping_mul(*h)),
                        _ => {}
                    }
                }
            }
            Edit::DataKind(kind) => {
                if let Some(l) = lines.iter_mut().find(|l| l.starts_with("DATA")) {
                    *l = format!("DATA {kind}");
                }
            }
            Edit::DataByte(offset, v) if !data.is_empty() => {
                let n = data.len();
                data[offset % n] = *v;
            }
            Edit::LzfSize(first, v) if data.len() >= 8 => {
                let at = if *first { 0 } else { 4 };
                data[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
            Edit::Insert(offset, b) => {
                let at = offset % (data.len() + 1);
                data.splice(at..at, b.iter().copied());
            }
            Edit::Truncate(len) => cut = Some(*len),
            _ => {}
        }
    }
    let mut out = join(&lines, &data);
    if let Some(len) = cut {
        out.truncate(len % (out.len() + 1));
    }
    out
}

/// What a decoded cloud must satisfy.
fn check_cloud(cloud: &DecodedCloud) {
    let n = cloud.width as usize * cloud.height as usize;
    assert!(check_dimensions(cloud.width.into(), cloud.height.into()).is_ok());
    assert_eq!(
        cloud.points.len(),
        n,
        "points for {}x{}",
        cloud.width,
        cloud.height
    );
    if let Some(labels) = &cloud.labels {
        assert_eq!(labels.len(), n);
    }
}

/// Decode `bytes` as PCD and as PLY: never a panic, a consistent cloud or an error that says
/// something, and no allocation far beyond the file's size.
fn check_decoders(bytes: &[u8]) -> Result<(), TestCaseError> {
    let limit = allocation_limit(bytes.len());
    type Decoder = fn(&[u8]) -> Result<DecodedCloud, PcdProblem>;
    for (what, decode) in [
        ("PCD", decode_pcd as Decoder),
        ("PLY", decode_ply as Decoder),
    ] {
        let (result, largest) = largest_allocation(|| decode(bytes));
        prop_assert!(
            largest <= limit,
            "{what}: a {}-byte file made a {largest}-byte allocation",
            bytes.len()
        );
        match result {
            Ok(cloud) => check_cloud(&cloud),
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
    }
    Ok(())
}

/// What `read_frame` must return: a consistent frame whose header, when organized, the
/// `camera/points` receiver accepts.
fn check_frame(frame: &ReplayedFrame) {
    let n = frame.header.width as usize * frame.header.height as usize;
    assert_eq!(frame.points.len(), n);
    assert_eq!(frame.header.has_labels == 1, frame.labels.is_some());
    if let Some(labels) = &frame.labels {
        assert_eq!(labels.len(), n);
    }
    if frame.require_organized().is_ok() {
        let camera = frame.camera_frame();
        assert!(
            camera.is_ok(),
            "an organized frame is refused: {:?}",
            camera.err()
        );
        let direct = CameraFrame::from_header(&frame.header, &frame.points);
        assert!(direct.is_ok());
    }
}

/// A JSON value to put in place of one in the sidecar.
fn json_value() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("null".to_string()),
        Just("0".to_string()),
        Just("-1".to_string()),
        Just("1e39".to_string()),
        Just("1e999".to_string()),
        Just("-0.0".to_string()),
        Just("3.4028235e38".to_string()),
        Just("18446744073709551616".to_string()),
        Just("4294967295".to_string()),
        Just("true".to_string()),
        Just("\"x\"".to_string()),
        Just("[]".to_string()),
        Just("{}".to_string()),
        Just("[1.0, 0.0]".to_string()),
        (-2.0f64..2.0).prop_map(|v| v.to_string()),
    ]
}

/// Replace the `k`-th (wrapped) JSON number, `null`, `true` or `false` of `text` by `value`.
fn replace_json_scalar(text: &str, k: usize, value: &str) -> String {
    let bytes = text.as_bytes();
    let mut spans = Vec::new();
    let mut i = 0;
    let mut in_string = false;
    while i < bytes.len() {
        let b = bytes[i];
        if b == b'"' {
            in_string = !in_string;
            i += 1;
        } else if !in_string && (b == b'-' || b.is_ascii_alphanumeric()) {
            let start = i;
            while i < bytes.len()
                && (bytes[i].is_ascii_alphanumeric() || b"+-.".contains(&bytes[i]))
            {
                i += 1;
            }
            spans.push(start..i);
        } else {
            i += 1;
        }
    }
    if spans.is_empty() {
        return text.to_string();
    }
    let span = spans[k % spans.len()].clone();
    format!("{}{value}{}", &text[..span.start], &text[span.end..])
}

proptest! {
    #![proptest_config(fuzz_config(600))]

    /// Valid PCD files (ascii, binary, binary_compressed) with their header and data edited.
    #[test]
    fn fuzz_pcd_mutated(frame in frame(), edits in proptest::collection::vec(edit(), 0..4)) {
        let valid = encode(&frame);
        let decoded = decode_pcd(&valid);
        prop_assert!(decoded.is_ok(), "a valid {frame:?} is refused: {:?}", decoded.err());
        check_decoders(&apply(valid, &edits))?;
    }

    /// Random bytes, with and without a plausible PCD or PLY header in front.
    #[test]
    fn fuzz_pcd_and_ply_random_bytes(
        prefix in prop_oneof![
            Just(String::new()),
            Just("VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\n\
                  HEIGHT 2\nPOINTS 4\nDATA binary\n".to_string()),
            Just("ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n\
                  property float y\nproperty float z\nproperty uchar red\n\
                  property uchar green\nproperty uchar blue\nend_header\n".to_string()),
        ],
        bytes in proptest::collection::vec(any::<u8>(), 0..512),
    ) {
        let mut file = prefix.into_bytes();
        file.extend(bytes);
        check_decoders(&file)?;
    }

    /// PLY files with their header lines edited (counts, types, list properties, formats).
    #[test]
    fn fuzz_ply_mutated(
        count in 0usize..6,
        ascii in any::<bool>(),
        edits in proptest::collection::vec(
            (any::<usize>(), any::<usize>(), prop_oneof![
                header_value(),
                Just("list uchar int".to_string()),
                Just("list uint float".to_string()),
                Just("double".to_string()),
                Just("uchar".to_string()),
                Just("face".to_string()),
                Just("binary_big_endian".to_string()),
                Just("ascii".to_string()),
            ]),
            0..4,
        ),
        tail in proptest::collection::vec(any::<u8>(), 0..32),
    ) {
        let format = if ascii { "ascii" } else { "binary_little_endian" };
        let mut text = format!(
            "ply\nformat {format} 1.0\ncomment width {count}\ncomment height 1\n\
             element vertex {count}\nproperty float x\nproperty float y\nproperty float z\n\
             property uchar red\nproperty uchar green\nproperty uchar blue\n\
             element face 1\nproperty list uchar int vertex_indices\nend_header\n"
        ).into_bytes();
        for i in 0..count {
            if ascii {
                text.extend(format!("{} 0.5 1.0 10 20 30\n", i as f32 * 0.1).into_bytes());
            } else {
                for v in [i as f32 * 0.1, 0.5, 1.0] {
                    text.extend(v.to_le_bytes());
                }
                text.extend([10, 20, 30]);
            }
        }
        if ascii { text.extend(b"3 0 1 2\n") } else { text.extend([3, 0, 0, 0, 0]) }
        let valid = decode_ply(&text);
        prop_assert!(valid.is_ok() || count == 0, "a valid PLY is refused: {:?}", valid.err());
        let (mut lines, data) = split_ply(&text);
        for (line, token, value) in &edits {
            let n = lines.len();
            let l = &mut lines[line % n];
            let mut tokens: Vec<String> = l.split_ascii_whitespace().map(str::to_string).collect();
            if tokens.len() > 1 {
                let k = 1 + token % (tokens.len() - 1);
                tokens[k] = value.clone();
            }
            *l = tokens.join(" ");
        }
        let mut file = join(&lines, &data);
        file.extend(tail);
        check_decoders(&file)?;
    }
}

/// Header lines (up to `end_header`) and the rest of a PLY file.
fn split_ply(bytes: &[u8]) -> (Vec<String>, Vec<u8>) {
    let text_end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .map_or(bytes.len(), |i| i + 11);
    let header = String::from_utf8_lossy(&bytes[..text_end]);
    (
        header.lines().map(str::to_string).collect(),
        bytes[text_end..].to_vec(),
    )
}

proptest! {
    #![proptest_config(fuzz_config(150))]

    /// A recorded frame (PCD and sidecar files) with a value of its sidecar replaced, or its
    /// sidecar's bytes changed: `read_frame` returns a consistent frame or an error naming the
    /// sidecar, and never panics.
    #[test]
    fn fuzz_sidecar_mutated(
        frame in frame(),
        value_edits in proptest::collection::vec((any::<usize>(), json_value()), 0..3),
        byte_edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..2),
        cut in prop_oneof![4 => Just(usize::MAX), 1 => any::<usize>()],
        support_plane in any::<bool>(),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.pcd");
        let n = (frame.width * frame.height) as usize;
        let lbl = labels(n);
        let data = if frame.data == Encoding::Compressed {
            PcdData::BinaryCompressed
        } else {
            PcdData::Binary
        };
        write_frame_as(
            &path,
            &meta(frame.width, frame.height),
            &points(n),
            frame.labelled.then_some(&lbl[..]),
            data,
        )
        .unwrap();
        let defaults = if support_plane { ReplayDefaults::default() } else { ReplayDefaults::fixed() };
        let valid = read_frame(&path, &defaults);
        prop_assert!(valid.is_ok(), "a valid recording is refused: {:?}", valid.err());
        let sidecar = sidecar_path(&path);
        let mut text = std::fs::read_to_string(&sidecar).unwrap();
        for (k, value) in &value_edits {
            text = replace_json_scalar(&text, *k, value);
        }
        let mut bytes = text.into_bytes();
        for (offset, v) in &byte_edits {
            let len = bytes.len();
            bytes[offset % len] = *v;
        }
        if cut != usize::MAX {
            bytes.truncate(cut % (bytes.len() + 1));
        }
        std::fs::write(&sidecar, &bytes).unwrap();
        match read_frame(&path, &defaults) {
            Ok(frame) => check_frame(&frame),
            Err(e) => {
                let text = e.to_string();
                prop_assert!(text.contains("f.pcd"), "{text}");
            }
        }
        let without = super::read_frame_without_sidecar(&path, &defaults);
        prop_assert!(without.is_ok(), "the PCD alone is valid: {:?}", without.err());
        check_frame(&without.unwrap());
    }
}

/// Found by `fuzz_pcd_mutated`: an ascii file of 6 rows whose header claims 640 x 640 points
/// made the reader reserve 6.5 MB (20 MB for 1280 x 1024) before finding it truncated.
#[test]
fn a_lying_ascii_header_reserves_no_memory_for_points_that_are_not_there() {
    let frame = Frame {
        width: 6,
        height: 1,
        labelled: false,
        data: Encoding::Ascii,
    };
    for (w, h) in [(640, 640), (1280, 1024)] {
        let file = apply(encode(&frame), &[Edit::Dimensions(w, h)]);
        let (result, largest) = largest_allocation(|| decode_pcd(&file));
        let e = result.err().expect("truncated");
        assert!(
            e.to_string()
                .contains(&format!("header declares {} points, data holds 6", w * h)),
            "{e}"
        );
        assert!(
            largest < 64 << 10,
            "{largest} bytes for a {}-byte file",
            file.len()
        );
    }
}

/// Found by `fuzz_ply_mutated` (long run): a 268-byte binary PLY whose header declared
/// `element vertex 100000` made ply-rs reserve 800 KB (20 MB for 1,310,720) before finding the
/// data missing. Counts beyond the bytes after the header are now refused first.
#[test]
fn a_lying_ply_element_count_is_refused_before_reserving_room_for_it() {
    for (format, count) in [("binary_little_endian", 100_000), ("ascii", 1_310_720)] {
        let file = format!(
            "ply\nformat {format} 1.0\nelement vertex {count}\nproperty float x\n\
             property float y\nproperty float z\nproperty uchar red\nproperty uchar green\n\
             property uchar blue\nend_header\n0 0 0 1 2 3\n"
        );
        let (result, largest) = largest_allocation(|| decode_ply(file.as_bytes()));
        let e = result.err().expect("refused").to_string();
        assert!(
            e.contains(&format!(
                "element `vertex` declares {count} entries, but only 12 bytes"
            )),
            "{e}"
        );
        assert!(
            largest < 300 << 10,
            "{largest} bytes for a {}-byte file",
            file.len()
        );
    }
}

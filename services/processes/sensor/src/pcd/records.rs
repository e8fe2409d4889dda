//! The fields of a point record: which ones jumble reads ([`FieldLayout`], checked against the
//! types it accepts), the record's size and field offsets, and one record decoded into a
//! [`RawPoint`] from an ascii (pcd-rs) or a binary record.

use super::{PcdProblem, unpack_rgb};
use pcd_rs::{DynRecord, Field, ValueKind};

/// Bytes per binary record above which the schema is considered corrupt (a realistic PCL
/// record, even with normals, curvature and a 33-bin descriptor, is far below this).
const MAX_RECORD_BYTES: u64 = 4096;

fn value_size(kind: ValueKind) -> u64 {
    match kind {
        ValueKind::U8 | ValueKind::I8 => 1,
        ValueKind::U16 | ValueKind::I16 => 2,
        ValueKind::U32 | ValueKind::I32 | ValueKind::F32 => 4,
        ValueKind::F64 => 8,
    }
}

fn kind_name(kind: ValueKind) -> &'static str {
    match kind {
        ValueKind::U8 => "U 1",
        ValueKind::U16 => "U 2",
        ValueKind::U32 => "U 4",
        ValueKind::I8 => "I 1",
        ValueKind::I16 => "I 2",
        ValueKind::I32 => "I 4",
        ValueKind::F32 => "F 4",
        ValueKind::F64 => "F 8",
    }
}

/// How the colour of a point is stored.
#[derive(Clone, Copy)]
enum ColourField {
    /// `rgb`, `F 4` or `U 4`: `0x00RRGGBB`.
    Rgb(usize),
    /// `rgba`, `U 4`: `0xAARRGGBB`.
    Rgba(usize),
}

/// Indices of the fields this module uses, checked against the types it accepts.
pub(super) struct FieldLayout {
    xyz: [usize; 3],
    colour: ColourField,
    pub(super) label: Option<usize>,
}

fn field_problem(field: &str, reason: impl Into<String>) -> PcdProblem {
    PcdProblem::Field {
        field: field.to_string(),
        reason: reason.into(),
    }
}

pub(super) fn layout_fields(schema: &pcd_rs::Schema) -> Result<FieldLayout, PcdProblem> {
    let find = |name: &str| schema.iter().position(|f| f.name == name);
    let check = |name: &str, index: usize, allowed: &[ValueKind]| -> Result<usize, PcdProblem> {
        let def = &schema[index];
        if def.count != 1 {
            return Err(field_problem(name, format!("COUNT {} (want 1)", def.count)));
        }
        if !allowed.contains(&def.kind) {
            let want: Vec<_> = allowed.iter().map(|&k| kind_name(k)).collect();
            return Err(field_problem(
                name,
                format!(
                    "TYPE/SIZE {} not supported (want {})",
                    kind_name(def.kind),
                    want.join(" or ")
                ),
            ));
        }
        Ok(index)
    };
    let floats = [ValueKind::F32, ValueKind::F64];
    let mut xyz = [0usize; 3];
    for (slot, name) in xyz.iter_mut().zip(["x", "y", "z"]) {
        let index = find(name).ok_or_else(|| field_problem(name, "missing"))?;
        *slot = check(name, index, &floats)?;
    }
    let colour = match (find("rgb"), find("rgba")) {
        (Some(i), _) => ColourField::Rgb(check("rgb", i, &[ValueKind::F32, ValueKind::U32])?),
        (None, Some(i)) => ColourField::Rgba(check("rgba", i, &[ValueKind::U32])?),
        (None, None) => {
            return Err(field_problem(
                "rgb",
                "missing (need colour: an `rgb` or `rgba` field)",
            ));
        }
    };
    let label = match find("label") {
        Some(i) => Some(check(
            "label",
            i,
            &[
                ValueKind::U8,
                ValueKind::U16,
                ValueKind::U32,
                ValueKind::I8,
                ValueKind::I16,
                ValueKind::I32,
            ],
        )?),
        None => None,
    };
    Ok(FieldLayout { xyz, colour, label })
}

fn float_of(field: &Field) -> Option<f32> {
    match field {
        Field::F32(v) => v.first().copied(),
        Field::F64(v) => v.first().map(|&x| x as f32),
        _ => None,
    }
}

fn label_of(field: &Field) -> Option<i64> {
    match field {
        Field::U8(v) => v.first().map(|&x| x.into()),
        Field::U16(v) => v.first().map(|&x| x.into()),
        Field::U32(v) => v.first().map(|&x| x.into()),
        Field::I8(v) => v.first().map(|&x| x.into()),
        Field::I16(v) => v.first().map(|&x| x.into()),
        Field::I32(v) => v.first().map(|&x| x.into()),
        _ => None,
    }
}

fn colour_of(record: &DynRecord, colour: ColourField) -> Option<[u8; 4]> {
    match colour {
        ColourField::Rgb(i) => match record.0.get(i)? {
            Field::F32(v) => v.first().map(|c| unpack_rgb(c.to_bits(), 255)),
            Field::U32(v) => v.first().map(|&c| unpack_rgb(c, 255)),
            _ => None,
        },
        ColourField::Rgba(i) => match record.0.get(i)? {
            Field::U32(v) => v.first().map(|&c| unpack_rgb(c, (c >> 24) as u8)),
            _ => None,
        },
    }
}

/// One point as stored, before the viewpoint transform and the label range check.
pub(super) struct RawPoint {
    pub(super) xyz: [f32; 3],
    pub(super) rgba: [u8; 4],
    pub(super) label: Option<i64>,
}

pub(super) fn raw_from_dyn(record: &DynRecord, layout: &FieldLayout) -> Option<RawPoint> {
    let mut xyz = [0.0f32; 3];
    for (value, &i) in xyz.iter_mut().zip(&layout.xyz) {
        *value = float_of(record.0.get(i)?)?;
    }
    let label = match layout.label {
        Some(i) => Some(label_of(record.0.get(i)?)?),
        None => None,
    };
    Some(RawPoint {
        xyz,
        rgba: colour_of(record, layout.colour)?,
        label,
    })
}

fn le<const N: usize>(record: &[u8], offset: usize) -> Option<[u8; N]> {
    record.get(offset..offset.checked_add(N)?)?.try_into().ok()
}

/// Decode one little-endian binary record (`offsets[i]` = byte offset of field `i`).
pub(super) fn raw_from_binary(
    record: &[u8],
    layout: &FieldLayout,
    offsets: &[usize],
    schema: &pcd_rs::Schema,
) -> Option<RawPoint> {
    let field = |i: usize| Some((schema.fields.get(i)?.kind, *offsets.get(i)?));
    let mut xyz = [0.0f32; 3];
    for (value, &i) in xyz.iter_mut().zip(&layout.xyz) {
        *value = match field(i)? {
            (ValueKind::F32, off) => f32::from_le_bytes(le(record, off)?),
            (ValueKind::F64, off) => f64::from_le_bytes(le(record, off)?) as f32,
            _ => return None,
        };
    }
    // `F 4` and `U 4` colours share the same bit pattern.
    let rgba = match layout.colour {
        ColourField::Rgb(i) => unpack_rgb(u32::from_le_bytes(le(record, field(i)?.1)?), 255),
        ColourField::Rgba(i) => {
            let c = u32::from_le_bytes(le(record, field(i)?.1)?);
            unpack_rgb(c, (c >> 24) as u8)
        }
    };
    let label = match layout.label {
        Some(i) => Some(match field(i)? {
            (ValueKind::U8, off) => u8::from_le_bytes(le(record, off)?).into(),
            (ValueKind::U16, off) => u16::from_le_bytes(le(record, off)?).into(),
            (ValueKind::U32, off) => u32::from_le_bytes(le(record, off)?).into(),
            (ValueKind::I8, off) => i8::from_le_bytes(le(record, off)?).into(),
            (ValueKind::I16, off) => i16::from_le_bytes(le(record, off)?).into(),
            (ValueKind::I32, off) => i32::from_le_bytes(le(record, off)?).into(),
            _ => return None,
        }),
        None => None,
    };
    Some(RawPoint { xyz, rgba, label })
}

/// Bytes in one binary record, refused above [`MAX_RECORD_BYTES`] (or on overflow) before any
/// data is read.
pub(super) fn record_bytes(schema: &pcd_rs::Schema) -> Result<u64, PcdProblem> {
    schema
        .iter()
        .try_fold(0u64, |acc, f| {
            f.count
                .checked_mul(value_size(f.kind))
                .and_then(|b| acc.checked_add(b))
        })
        .filter(|&b| b <= MAX_RECORD_BYTES)
        .ok_or_else(|| {
            PcdProblem::Header(format!(
                "a point record would exceed {MAX_RECORD_BYTES} bytes (corrupt COUNT/SIZE?)"
            ))
        })
}

/// Bytes of each field in a binary record (`SIZE * COUNT`); call after [`record_bytes`]
/// accepted the schema.
pub(super) fn field_bytes(schema: &pcd_rs::Schema) -> Vec<usize> {
    // Cannot overflow: the sum is bounded by MAX_RECORD_BYTES (record_bytes).
    schema
        .iter()
        .map(|f| (f.count * value_size(f.kind)) as usize)
        .collect()
}

/// Byte offset of each field in a binary record; call after [`record_bytes`] accepted the
/// schema.
pub(super) fn field_offsets(schema: &pcd_rs::Schema) -> Vec<usize> {
    schema
        .iter()
        .scan(0usize, |offset, f| {
            let start = *offset;
            // Cannot overflow: the sum is bounded by MAX_RECORD_BYTES (record_bytes).
            *offset += (f.count * value_size(f.kind)) as usize;
            Some(start)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::super::{ReplayDefaults, read_frame};

    #[test]
    fn hand_written_binary_with_mixed_types() {
        let (_dir, path) = temp_file("mixed.pcd");
        let header = "VERSION 0.7\nFIELDS x y z normal_x rgba label\nSIZE 4 4 8 4 4 4\n\
                      TYPE F F F F U I\nCOUNT 1 1 1 1 1 1\nWIDTH 2\nHEIGHT 2\n\
                      VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA binary\n";
        let mut bytes = header.as_bytes().to_vec();
        for i in 0..4i32 {
            let f = i as f32;
            bytes.extend((0.5 * f).to_le_bytes());
            bytes.extend((-0.25 * f).to_le_bytes());
            bytes.extend((1.0 + 0.125 * f as f64).to_le_bytes());
            bytes.extend(9.0f32.to_le_bytes());
            bytes.extend((0x80_10_20_30u32 + i as u32).to_le_bytes());
            bytes.extend((i * 7).to_le_bytes());
        }
        std::fs::write(&path, &bytes).unwrap();
        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert_eq!(frame.points[3].xyz(), [1.5, -0.75, 1.375]);
        assert_eq!(frame.points[2].rgba, [0x10, 0x20, 0x32, 0x80]);
        assert_eq!(frame.labels.as_deref(), Some(&[0, 7, 14, 21][..]));

        // A negative label in the last record.
        let last_label = bytes.len() - 4;
        bytes[last_label..].copy_from_slice(&(-3i32).to_le_bytes());
        let e = rejection(&path, &bytes);
        assert!(
            e.ends_with("bad data at point 3: label -3 outside 0..=65535"),
            "{e}"
        );
    }
}

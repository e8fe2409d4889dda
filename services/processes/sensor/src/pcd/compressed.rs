//! `DATA binary_compressed`, as PCL writes it (`pcl::PCDWriter::writeBinaryCompressed`): a
//! little-endian `u32` compressed size, a `u32` uncompressed size, then one LZF stream. The
//! uncompressed bytes are column-major: every point's first field, then every point's second
//! field, and so on, each field `SIZE * COUNT` bytes per point.
//!
//! Both sizes come from the file, so both are checked -- the compressed one against the bytes
//! that are there, the uncompressed one against what the header's points and fields need --
//! before anything is allocated.

use super::PcdProblem;

/// The two `u32` sizes in front of the LZF stream.
const SIZES_BYTES: usize = 8;

/// Largest decompressed data section: a 1280 x 1024 cloud with a 400-byte record (xyz, colour,
/// normals, a 33-bin descriptor and more) stays below it.
const MAX_DATA_BYTES: usize = 512 << 20;

/// An LZF token of 3 bytes copies at most 264 bytes, so a stream of `n` bytes decodes to at
/// most 88 n: a larger uncompressed size is a lie, refused before allocating for it.
const MAX_LZF_RATIO: usize = 88;

/// The data section of a `binary_compressed` file, decompressed and re-laid row-major (one
/// `record_bytes` record per point, as `DATA binary` holds it). `field_bytes` are the bytes of
/// each field in one record, in header order.
pub(super) fn decompress_records(
    data: &[u8],
    points: usize,
    field_bytes: &[usize],
) -> Result<Vec<u8>, PcdProblem> {
    let record_bytes: usize = field_bytes.iter().sum();
    // Bounded: points <= MAX_CLOUD_POINTS, record_bytes <= MAX_RECORD_BYTES.
    let want = points * record_bytes;
    let (compressed, uncompressed) = match (read_u32(data, 0), read_u32(data, 4)) {
        (Some(c), Some(u)) => (c as usize, u as usize),
        _ => {
            return Err(compressed_problem(format!(
                "{} data bytes, fewer than the {SIZES_BYTES} of the two sizes",
                data.len()
            )));
        }
    };
    let stream = &data[SIZES_BYTES..];
    if compressed > stream.len() {
        return Err(compressed_problem(format!(
            "header says {compressed} compressed bytes, the file holds {}",
            stream.len()
        )));
    }
    if uncompressed != want {
        return Err(compressed_problem(format!(
            "header says {uncompressed} uncompressed bytes, but {points} points of \
             {record_bytes} bytes need {want}"
        )));
    }
    if want > MAX_DATA_BYTES {
        return Err(compressed_problem(format!(
            "{want} uncompressed bytes, more than the {MAX_DATA_BYTES}-byte limit"
        )));
    }
    if want > compressed.saturating_mul(MAX_LZF_RATIO) {
        return Err(compressed_problem(format!(
            "{compressed} compressed bytes cannot hold the {want} uncompressed bytes of \
             {points} points"
        )));
    }
    let mut columns = vec![0u8; want];
    let written = lzf_rust::decompress(&stream[..compressed], &mut columns)
        .map_err(|e| compressed_problem(format!("LZF stream: {e}")))?;
    if written != want {
        return Err(compressed_problem(format!(
            "LZF stream decodes to {written} bytes, want {want}"
        )));
    }
    Ok(rows_of_columns(&columns, points, field_bytes))
}

/// The `binary_compressed` data section of row-major `records` (`field_bytes` per field, in
/// header order): the two sizes and the LZF stream of the column-major bytes.
pub(super) fn compress_records(
    records: &[u8],
    points: usize,
    field_bytes: &[usize],
) -> Result<Vec<u8>, String> {
    let columns = columns_of_rows(records, points, field_bytes);
    let too_large = || format!("{} bytes of data do not fit a u32 size", columns.len());
    let uncompressed = u32::try_from(columns.len()).map_err(|_| too_large())?;
    // Incompressible data grows by one control byte per 32 literals.
    let mut stream = vec![0u8; lzf_rust::max_compressed_size(columns.len())];
    let n = lzf_rust::compress(&columns, &mut stream).map_err(|e| format!("LZF: {e}"))?;
    stream.truncate(n);
    let compressed = u32::try_from(n).map_err(|_| too_large())?;
    let mut out = Vec::with_capacity(SIZES_BYTES + n);
    out.extend(compressed.to_le_bytes());
    out.extend(uncompressed.to_le_bytes());
    out.extend(stream);
    Ok(out)
}

fn read_u32(data: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(data.get(at..at + 4)?.try_into().ok()?))
}

fn compressed_problem(reason: String) -> PcdProblem {
    PcdProblem::Header(format!("DATA binary_compressed: {reason}"))
}

/// Row-major records from column-major fields (`columns.len() == points * record`).
fn rows_of_columns(columns: &[u8], points: usize, field_bytes: &[usize]) -> Vec<u8> {
    let record: usize = field_bytes.iter().sum();
    let mut rows = vec![0u8; columns.len()];
    let (mut column_start, mut offset) = (0, 0);
    for &size in field_bytes {
        let column = &columns[column_start..column_start + points * size];
        for (i, value) in column.chunks_exact(size).enumerate() {
            rows[i * record + offset..i * record + offset + size].copy_from_slice(value);
        }
        column_start += points * size;
        offset += size;
    }
    rows
}

/// Column-major fields from row-major records (`rows.len() == points * record`).
fn columns_of_rows(rows: &[u8], points: usize, field_bytes: &[usize]) -> Vec<u8> {
    let record: usize = field_bytes.iter().sum();
    let mut columns = Vec::with_capacity(rows.len());
    let mut offset = 0;
    for &size in field_bytes {
        for row in rows.chunks_exact(record).take(points) {
            columns.extend_from_slice(&row[offset..offset + size]);
        }
        offset += size;
    }
    columns
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn column_layout_round_trips_and_is_column_major() {
        // Three points of a 2-byte and a 1-byte field: rows a0 a1 b | ...
        let rows = [1u8, 2, 3, 4, 5, 6, 7, 8, 9];
        let columns = columns_of_rows(&rows, 3, &[2, 1]);
        assert_eq!(columns, [1, 2, 4, 5, 7, 8, 3, 6, 9]);
        assert_eq!(rows_of_columns(&columns, 3, &[2, 1]), rows);
        let data = compress_records(&rows, 3, &[2, 1]).unwrap();
        assert_eq!(decompress_records(&data, 3, &[2, 1]).unwrap(), rows);
    }

    #[test]
    fn sizes_that_disagree_with_the_file_or_the_header_are_refused() {
        let rows: Vec<u8> = (0..400u32).map(|i| (i % 7) as u8).collect();
        let data = compress_records(&rows, 100, &[4]).unwrap();
        let text = |data: &[u8], points| decompress_records(data, points, &[4]).unwrap_err();
        let e = text(&data[..5], 100).to_string();
        assert!(e.contains("5 data bytes, fewer than the 8"), "{e}");
        let e = text(&data[..data.len() - 1], 100).to_string();
        assert!(e.contains("compressed bytes, the file holds"), "{e}");
        let e = text(&data, 99).to_string();
        assert!(
            e.contains("says 400 uncompressed bytes, but 99 points of 4 bytes need 396"),
            "{e}"
        );
        // A huge claimed size is refused by the header check, before any allocation.
        let mut huge = data.clone();
        huge[4..8].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = text(&huge, 100).to_string();
        assert!(e.contains("says 4294967295 uncompressed bytes"), "{e}");
        // Sizes that agree with a header of many points but not with the stream's length.
        let mut short = data[..SIZES_BYTES].to_vec();
        short.extend([0u8; 10]);
        short[..4].copy_from_slice(&10u32.to_le_bytes());
        short[4..8].copy_from_slice(&4000u32.to_le_bytes());
        let e = text(&short, 1000).to_string();
        assert!(
            e.contains("10 compressed bytes cannot hold the 4000 uncompressed bytes"),
            "{e}"
        );
        short[4..8].copy_from_slice(&(1u32 << 30).to_le_bytes());
        let e = decompress_records(&short, 1 << 20, &[1024])
            .unwrap_err()
            .to_string();
        assert!(e.contains("more than the 536870912-byte limit"), "{e}");
    }
}

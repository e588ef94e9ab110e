//! LZF, the compression of PCD's `binary_compressed` bodies (PCL bundles
//! liblzf). Written here because the `lzf` crate refuses to emit output longer
//! than its input, which incompressible data such as filtered float
//! coordinates needs (LZF expands by at most 1/32).

/// Largest back-reference distance and length the format can express.
const MAX_OFFSET: usize = 1 << 13;
const MAX_MATCH: usize = (1 << 8) + (1 << 3);
const MAX_LITERAL_RUN: usize = 32;
const HASH_LOG: u32 = 16;

/// LZF-compresses `input` (greedy, one hash probe per position, as liblzf).
pub fn compress(input: &[u8]) -> Vec<u8> {
    let n = input.len();
    let mut table = vec![0usize; 1 << HASH_LOG]; // position + 1; 0 is empty
    let mut out = Vec::with_capacity(n + n / MAX_LITERAL_RUN + 8);
    let mut literal_start = 0;
    let mut ip = 0;
    while ip + 2 < n {
        let h = hash(&input[ip..ip + 3]);
        let candidate = table[h];
        table[h] = ip + 1;
        if candidate > 0 {
            let r = candidate - 1;
            let distance = ip - r - 1;
            if distance < MAX_OFFSET && input[r..r + 3] == input[ip..ip + 3] {
                let max = (n - ip).min(MAX_MATCH);
                let mut len = 3;
                while len < max && input[r + len] == input[ip + len] {
                    len += 1;
                }
                push_literals(&mut out, &input[literal_start..ip]);
                let l = len - 2;
                let high = (distance >> 8) as u8;
                if l < 7 {
                    out.push(high | ((l as u8) << 5));
                } else {
                    out.push(high | (7 << 5));
                    out.push((l - 7) as u8);
                }
                out.push(distance as u8);
                ip += len;
                literal_start = ip;
                continue;
            }
        }
        ip += 1;
    }
    push_literals(&mut out, &input[literal_start..]);
    out
}

/// Decompresses an LZF stream that must expand to exactly `expected` bytes.
pub fn decompress(input: &[u8], expected: usize) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(expected);
    let mut i = 0;
    while i < input.len() {
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < MAX_LITERAL_RUN {
            let len = ctrl + 1;
            if i + len > input.len() {
                return Err(format!("a literal run at byte {} passes the end", i - 1));
            }
            if out.len() + len > expected {
                return Err(format!(
                    "the data expands past the declared {expected} bytes"
                ));
            }
            out.extend_from_slice(&input[i..i + len]);
            i += len;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                let Some(&more) = input.get(i) else {
                    return Err("a back-reference is cut off at the end".into());
                };
                len += more as usize;
                i += 1;
            }
            let Some(&low) = input.get(i) else {
                return Err("a back-reference is cut off at the end".into());
            };
            i += 1;
            let distance = ((ctrl & 0x1f) << 8) + low as usize + 1;
            let len = len + 2;
            if distance > out.len() {
                return Err(format!(
                    "a back-reference at byte {} points before the start",
                    i - 2
                ));
            }
            if out.len() + len > expected {
                return Err(format!(
                    "the data expands past the declared {expected} bytes"
                ));
            }
            let start = out.len() - distance;
            for k in 0..len {
                let b = out[start + k];
                out.push(b);
            }
        }
    }
    if out.len() != expected {
        return Err(format!(
            "the data expands to {} bytes, not the declared {expected}",
            out.len()
        ));
    }
    Ok(out)
}

/// The most bytes an LZF stream of `compressed_len` bytes can expand to: a
/// 3-byte back-reference copies at most 264. A body that claims more is
/// refused before anything is allocated for it.
pub fn max_expansion(compressed_len: usize) -> u128 {
    compressed_len as u128 * (MAX_MATCH / 3) as u128 + 1
}

fn push_literals(out: &mut Vec<u8>, literals: &[u8]) {
    for run in literals.chunks(MAX_LITERAL_RUN) {
        out.push((run.len() - 1) as u8);
        out.extend_from_slice(run);
    }
}

fn hash(b: &[u8]) -> usize {
    let v = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
    (v.wrapping_mul(2_654_435_761) >> (32 - HASH_LOG)) as usize
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn repetitive_data_compresses_and_random_data_expands_little() {
        let rep: Vec<u8> = (0..100_000).map(|i| (i % 7) as u8).collect();
        let c = compress(&rep);
        assert!(c.len() < rep.len() / 50, "{}", c.len());
        assert_eq!(decompress(&c, rep.len()).unwrap(), rep);
        let mut x = 1u64;
        let noise: Vec<u8> = (0..100_000)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        let c = compress(&noise);
        assert!(c.len() <= noise.len() + noise.len() / 32 + 1);
        assert_eq!(decompress(&c, noise.len()).unwrap(), noise);
    }

    #[test]
    fn malformed_streams_are_errors() {
        assert!(decompress(&[5, 1, 2], 6).is_err()); // literal run past the end
        assert!(decompress(&[0x20, 0x00], 3).is_err()); // reference before start
        assert!(decompress(&[0, 9, 0x20, 0x00], 3).is_err()); // expands past 3
        assert!(decompress(&[0, 9], 2).is_err()); // short of the declared size
        assert!(decompress(&[0xe0], 10).is_err()); // cut-off long reference
    }

    proptest! {
        #[test]
        fn round_trips(data in prop::collection::vec(0u8..4, 0..3000)) {
            let c = compress(&data);
            prop_assert_eq!(decompress(&c, data.len()).unwrap(), data);
        }

        #[test]
        fn arbitrary_streams_never_panic(data in prop::collection::vec(any::<u8>(), 0..300), n in 0usize..2000) {
            let _ = decompress(&data, n);
        }
    }
}

//! PLY scalar types and their two spellings (`uchar` / `uint8`, …).

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

/// How a type was spelled in the header: the original `char`/`uchar`/`float`
/// names or the sized `int8`/`uint8`/`float32` names. Kept so that a file
/// written back declares its properties exactly as it was read.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Spelling {
    Classic,
    Sized,
}

/// A scalar type together with the spelling the header used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TypeName {
    pub scalar: ScalarType,
    pub spelling: Spelling,
}

impl TypeName {
    pub const fn new(scalar: ScalarType, spelling: Spelling) -> Self {
        Self { scalar, spelling }
    }

    /// Parses either spelling of a type name.
    pub fn parse(name: &str) -> Option<Self> {
        use ScalarType::*;
        use Spelling::*;
        let (scalar, spelling) = match name {
            "char" => (I8, Classic),
            "uchar" => (U8, Classic),
            "short" => (I16, Classic),
            "ushort" => (U16, Classic),
            "int" => (I32, Classic),
            "uint" => (U32, Classic),
            "float" => (F32, Classic),
            "double" => (F64, Classic),
            "int8" => (I8, Sized),
            "uint8" => (U8, Sized),
            "int16" => (I16, Sized),
            "uint16" => (U16, Sized),
            "int32" => (I32, Sized),
            "uint32" => (U32, Sized),
            "float32" => (F32, Sized),
            "float64" => (F64, Sized),
            _ => return None,
        };
        Some(Self { scalar, spelling })
    }

    /// The name as written in a header.
    pub fn as_str(self) -> &'static str {
        use ScalarType::*;
        match (self.spelling, self.scalar) {
            (Spelling::Classic, I8) => "char",
            (Spelling::Classic, U8) => "uchar",
            (Spelling::Classic, I16) => "short",
            (Spelling::Classic, U16) => "ushort",
            (Spelling::Classic, I32) => "int",
            (Spelling::Classic, U32) => "uint",
            (Spelling::Classic, F32) => "float",
            (Spelling::Classic, F64) => "double",
            (Spelling::Sized, I8) => "int8",
            (Spelling::Sized, U8) => "uint8",
            (Spelling::Sized, I16) => "int16",
            (Spelling::Sized, U16) => "uint16",
            (Spelling::Sized, I32) => "int32",
            (Spelling::Sized, U32) => "uint32",
            (Spelling::Sized, F32) => "float32",
            (Spelling::Sized, F64) => "float64",
        }
    }
}

impl ScalarType {
    /// Size in bytes of one value.
    pub const fn size(self) -> usize {
        use ScalarType::*;
        match self {
            I8 | U8 => 1,
            I16 | U16 => 2,
            I32 | U32 | F32 => 4,
            F64 => 8,
        }
    }

    pub const fn is_float(self) -> bool {
        matches!(self, ScalarType::F32 | ScalarType::F64)
    }

    /// Decodes one little-endian value. `bytes` must hold exactly `size()` bytes.
    pub fn decode_f64(self, bytes: &[u8]) -> f64 {
        use ScalarType::*;
        match self {
            I8 => bytes[0] as i8 as f64,
            U8 => bytes[0] as f64,
            I16 => i16::from_le_bytes([bytes[0], bytes[1]]) as f64,
            U16 => u16::from_le_bytes([bytes[0], bytes[1]]) as f64,
            I32 => i32::from_le_bytes(bytes[..4].try_into().unwrap()) as f64,
            U32 => u32::from_le_bytes(bytes[..4].try_into().unwrap()) as f64,
            F32 => f32::from_le_bytes(bytes[..4].try_into().unwrap()) as f64,
            F64 => f64::from_le_bytes(bytes[..8].try_into().unwrap()),
        }
    }

    /// Encodes `value` as little-endian bytes of this type, appending to `out`.
    /// Integers are rounded to nearest and saturate at the type's range.
    pub fn encode_f64(self, value: f64, out: &mut Vec<u8>) {
        use ScalarType::*;
        let r = value.round();
        match self {
            I8 => out.push(r as i8 as u8),
            U8 => out.push(r as u8),
            I16 => out.extend_from_slice(&(r as i16).to_le_bytes()),
            U16 => out.extend_from_slice(&(r as u16).to_le_bytes()),
            I32 => out.extend_from_slice(&(r as i32).to_le_bytes()),
            U32 => out.extend_from_slice(&(r as u32).to_le_bytes()),
            F32 => out.extend_from_slice(&(value as f32).to_le_bytes()),
            F64 => out.extend_from_slice(&value.to_le_bytes()),
        }
    }

    /// Parses one ASCII token into little-endian bytes appended to `out`.
    /// Integers must be in range; an integral float spelling (`3.0`) is accepted
    /// for integer types because several writers produce it.
    pub fn parse_ascii(self, token: &str, out: &mut Vec<u8>) -> Result<(), String> {
        use ScalarType::*;
        fn int<T: std::str::FromStr + TryFrom<i64>>(token: &str) -> Result<T, String> {
            if let Ok(v) = token.parse::<T>() {
                return Ok(v);
            }
            let f: f64 = token
                .parse()
                .map_err(|_| format!("'{token}' is not a number"))?;
            if f.fract() != 0.0 || !f.is_finite() || f.abs() > 9.0e15 {
                return Err(format!("'{token}' is not an integer"));
            }
            T::try_from(f as i64).map_err(|_| format!("'{token}' is out of range"))
        }
        let bad_float = |_| format!("'{token}' is not a number");
        match self {
            I8 => out.push(int::<i8>(token)? as u8),
            U8 => out.push(int::<u8>(token)?),
            I16 => out.extend_from_slice(&int::<i16>(token)?.to_le_bytes()),
            U16 => out.extend_from_slice(&int::<u16>(token)?.to_le_bytes()),
            I32 => out.extend_from_slice(&int::<i32>(token)?.to_le_bytes()),
            U32 => out.extend_from_slice(&int::<u32>(token)?.to_le_bytes()),
            F32 => out.extend_from_slice(&token.parse::<f32>().map_err(bad_float)?.to_le_bytes()),
            F64 => out.extend_from_slice(&token.parse::<f64>().map_err(bad_float)?.to_le_bytes()),
        }
        Ok(())
    }

    /// Formats one little-endian value as an ASCII token. Floats use the
    /// shortest text that reads back to the same bits.
    pub fn format_ascii(self, bytes: &[u8], out: &mut String) {
        use ScalarType::*;
        use std::fmt::Write;
        let _ = match self {
            I8 => write!(out, "{}", bytes[0] as i8),
            U8 => write!(out, "{}", bytes[0]),
            I16 => write!(out, "{}", i16::from_le_bytes([bytes[0], bytes[1]])),
            U16 => write!(out, "{}", u16::from_le_bytes([bytes[0], bytes[1]])),
            I32 => write!(
                out,
                "{}",
                i32::from_le_bytes(bytes[..4].try_into().unwrap())
            ),
            U32 => write!(
                out,
                "{}",
                u32::from_le_bytes(bytes[..4].try_into().unwrap())
            ),
            F32 => write!(
                out,
                "{}",
                f32::from_le_bytes(bytes[..4].try_into().unwrap())
            ),
            F64 => write!(
                out,
                "{}",
                f64::from_le_bytes(bytes[..8].try_into().unwrap())
            ),
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_spellings_parse_and_print_back() {
        for name in [
            "char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int8", "uint8",
            "int16", "uint16", "int32", "uint32", "float32", "float64",
        ] {
            let t = TypeName::parse(name).unwrap();
            assert_eq!(t.as_str(), name);
        }
        assert!(TypeName::parse("int64").is_none());
        assert_eq!(
            TypeName::parse("uint8").unwrap().scalar,
            TypeName::parse("uchar").unwrap().scalar
        );
    }

    #[test]
    fn ascii_integers_are_range_checked() {
        let mut out = Vec::new();
        assert!(ScalarType::U8.parse_ascii("255", &mut out).is_ok());
        assert!(ScalarType::U8.parse_ascii("256", &mut out).is_err());
        assert!(ScalarType::I8.parse_ascii("-129", &mut out).is_err());
        assert!(ScalarType::U16.parse_ascii("7.0", &mut out).is_ok());
        assert!(ScalarType::U16.parse_ascii("7.5", &mut out).is_err());
        assert!(ScalarType::F32.parse_ascii("abc", &mut out).is_err());
    }

    #[test]
    fn ascii_floats_round_trip_bits() {
        let mut s = String::new();
        let v = 0.1f32 + 1e-7;
        ScalarType::F32.format_ascii(&v.to_le_bytes(), &mut s);
        let mut out = Vec::new();
        ScalarType::F32.parse_ascii(&s, &mut out).unwrap();
        assert_eq!(out, v.to_le_bytes());
    }
}

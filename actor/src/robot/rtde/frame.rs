//! The package frame: a big-endian `uint16 size` (header included) + `uint8 type` +
//! payload; the type bytes, the codec's errors, the bounds-checked payload reader, and
//! reading one package from a stream.

use std::io::Read;

/// Bytes in a package header (`uint16 size` + `uint8 type`).
pub const HEADER_LEN: usize = 3;
/// Largest package the 16-bit size field can describe.
pub const MAX_PACKAGE_LEN: usize = u16::MAX as usize;
/// Longest text-message field (its length is one byte).
pub const MAX_TEXT_LEN: usize = u8::MAX as usize;
/// The protocol version this codec speaks.
pub const PROTOCOL_VERSION: u16 = 2;

/// Package type bytes.
pub mod kind {
    /// Request protocol version.
    pub const PROTOCOL_VERSION: u8 = b'V';
    /// Controller (URControl) version.
    pub const CONTROLLER_VERSION: u8 = b'v';
    /// Text message.
    pub const TEXT: u8 = b'M';
    /// Data package.
    pub const DATA: u8 = b'U';
    /// Setup outputs.
    pub const SETUP_OUTPUTS: u8 = b'O';
    /// Setup inputs.
    pub const SETUP_INPUTS: u8 = b'I';
    /// Start streaming.
    pub const START: u8 = b'S';
    /// Pause streaming.
    pub const PAUSE: u8 = b'P';
    /// Every known type byte.
    pub const ALL: [u8; 8] =
        [PROTOCOL_VERSION, CONTROLLER_VERSION, TEXT, DATA, SETUP_OUTPUTS, SETUP_INPUTS, START, PAUSE];
}

/// Why bytes could not be decoded or a package could not be encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RtdeError {
    /// Fewer bytes than the structure needs.
    #[error("{what}: need {needed} bytes, got {got}")]
    Short {
        /// What was being read.
        what: &'static str,
        /// Bytes needed.
        needed: usize,
        /// Bytes present.
        got: usize,
    },
    /// The header's size field disagrees with the bytes of the package.
    #[error(
        "size field says {declared} bytes but the package has {actual}; allowed: {HEADER_LEN}..={MAX_PACKAGE_LEN} and equal"
    )]
    SizeMismatch {
        /// Value of the size field.
        declared: usize,
        /// Bytes actually present.
        actual: usize,
    },
    /// A type byte this protocol does not define.
    #[error("unknown package type {0:#04x}; allowed: V v M U O I S P")]
    UnknownType(u8),
    /// Bytes left over after a package's last field.
    #[error("package '{package}': {extra} trailing bytes after the last field")]
    Trailing {
        /// Package type character.
        package: char,
        /// Bytes left over.
        extra: usize,
    },
    /// A field type name the protocol does not define.
    #[error(
        "unknown field type `{0}`; allowed: BOOL, UINT8, UINT32, UINT64, INT32, DOUBLE, VECTOR3D, VECTOR6D, VECTOR6INT32, VECTOR6UINT32"
    )]
    UnknownFieldType(String),
    /// Text that is not UTF-8 (the protocol's strings are ASCII).
    #[error("{what} is not valid UTF-8")]
    NotText {
        /// Which string.
        what: &'static str,
    },
    /// Something to encode does not fit its length field.
    #[error("{what} is {len} bytes; allowed: at most {max}")]
    TooLong {
        /// What was too long.
        what: &'static str,
        /// Its length.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// A value does not match its recipe slot.
    #[error("recipe field {index}: got a {got} value, the recipe says {expected}")]
    ValueType {
        /// Position in the recipe.
        index: usize,
        /// The recipe's type.
        expected: &'static str,
        /// The value's type.
        got: &'static str,
    },
    /// Wrong number of values for a recipe.
    #[error("recipe {recipe} has {expected} fields, got {got} values")]
    FieldCount {
        /// Recipe id.
        recipe: u8,
        /// Fields in the recipe.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A data package for another recipe.
    #[error("data package for recipe {got}, expected recipe {expected}")]
    RecipeId {
        /// Recipe the decoder holds.
        expected: u8,
        /// Recipe id in the package.
        got: u8,
    },
    /// A BOOL field or accepted flag that is neither 0 nor 1.
    #[error("BOOL field holds {0}; allowed: 0 or 1")]
    BadBool(u8),
    /// A setup request or reply without any variable.
    #[error("{0} lists no variables")]
    EmptyRecipe(&'static str),
}

/// A bounds-checked reader over a payload.
pub(super) struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    pub(super) fn new(bytes: &'a [u8]) -> Self {
        Cursor { bytes, pos: 0 }
    }
    pub(super) fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], RtdeError> {
        let got = self.bytes.len() - self.pos;
        if got < n {
            return Err(RtdeError::Short { what, needed: n, got });
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    pub(super) fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], RtdeError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }
    pub(super) fn u8(&mut self, what: &'static str) -> Result<u8, RtdeError> {
        Ok(self.take(1, what)?[0])
    }
    pub(super) fn u16(&mut self, what: &'static str) -> Result<u16, RtdeError> {
        Ok(u16::from_be_bytes(self.array(what)?))
    }
    pub(super) fn u32(&mut self, what: &'static str) -> Result<u32, RtdeError> {
        Ok(u32::from_be_bytes(self.array(what)?))
    }
    pub(super) fn f64(&mut self, what: &'static str) -> Result<f64, RtdeError> {
        Ok(f64::from_be_bytes(self.array(what)?))
    }
    pub(super) fn rest(&mut self) -> &'a [u8] {
        let s = &self.bytes[self.pos..];
        self.pos = self.bytes.len();
        s
    }
    pub(super) fn rest_text(&mut self, what: &'static str) -> Result<&'a str, RtdeError> {
        std::str::from_utf8(self.rest()).map_err(|_| RtdeError::NotText { what })
    }
    pub(super) fn done(&self, package: u8) -> Result<(), RtdeError> {
        let extra = self.bytes.len() - self.pos;
        if extra == 0 { Ok(()) } else { Err(RtdeError::Trailing { package: char::from(package), extra }) }
    }
}

/// One package: the header (size, `kind`) and `payload`.
pub(super) fn frame(kind: u8, payload: &[u8]) -> Result<Vec<u8>, RtdeError> {
    let len = HEADER_LEN + payload.len();
    if len > MAX_PACKAGE_LEN {
        return Err(RtdeError::TooLong { what: "package", len, max: MAX_PACKAGE_LEN });
    }
    let mut out = Vec::with_capacity(len);
    out.extend_from_slice(&(len as u16).to_be_bytes());
    out.push(kind);
    out.extend_from_slice(payload);
    Ok(out)
}

/// Splits one complete package (header included) into its type and payload, checking
/// the size field and the type byte.
pub fn split(bytes: &[u8]) -> Result<(u8, &[u8]), RtdeError> {
    if bytes.len() < HEADER_LEN {
        return Err(RtdeError::Short { what: "package header", needed: HEADER_LEN, got: bytes.len() });
    }
    let declared = usize::from(u16::from_be_bytes([bytes[0], bytes[1]]));
    if declared < HEADER_LEN || declared != bytes.len() {
        return Err(RtdeError::SizeMismatch { declared, actual: bytes.len() });
    }
    let kind = bytes[2];
    if !kind::ALL.contains(&kind) {
        return Err(RtdeError::UnknownType(kind));
    }
    Ok((kind, &bytes[HEADER_LEN..]))
}

/// Why a package could not be read from a stream.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The stream failed or closed.
    #[error("RTDE stream: {0}")]
    Io(#[from] std::io::Error),
    /// The bytes were not a valid package.
    #[error("RTDE package: {0}")]
    Rtde(#[from] RtdeError),
}

/// Reads one complete package (header included) from a byte stream.
pub fn read_package(r: &mut impl Read) -> Result<Vec<u8>, ReadError> {
    let mut header = [0u8; HEADER_LEN];
    r.read_exact(&mut header)?;
    let declared = usize::from(u16::from_be_bytes([header[0], header[1]]));
    if declared < HEADER_LEN {
        return Err(RtdeError::SizeMismatch { declared, actual: HEADER_LEN }.into());
    }
    if !kind::ALL.contains(&header[2]) {
        return Err(RtdeError::UnknownType(header[2]).into());
    }
    let mut bytes = vec![0u8; declared];
    bytes[..HEADER_LEN].copy_from_slice(&header);
    r.read_exact(&mut bytes[HEADER_LEN..])?;
    Ok(bytes)
}

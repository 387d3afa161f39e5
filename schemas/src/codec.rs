//! The one place that turns messages into wire bytes and back.
//!
//! Wire format: ROS 2 CDR, little-endian, with the 4-byte encapsulation header `00 01 00 00`
//! in front of the body, as ROS 2 and Foxglove expect. Decoding is strict: fixed-size arrays
//! must be complete, and nothing may follow the message except up to 3 bytes of alignment
//! padding (which ROS 2 serializers may append).

use byteorder::LittleEndian;
use cdr_encoding::CdrDeserializer;

use crate::messages::Message;

/// Encapsulation header of little-endian plain CDR (`CDR_LE`).
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Most trailing bytes accepted after a message: ROS 2 pads payloads to 4-byte alignment.
const MAX_TRAILING_PADDING: usize = 3;

/// A message could not be decoded. Names the message type and, where known, the field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// Fewer bytes than the encapsulation header.
    #[error("{type_name}: payload of {len} bytes is shorter than the 4-byte CDR header")]
    TooShort {
        /// Expected message type.
        type_name: &'static str,
        /// Payload length.
        len: usize,
    },
    /// The encapsulation header is not little-endian plain CDR.
    #[error("{type_name}: CDR header {header:02x?} is not little-endian CDR (00 01 xx xx)")]
    BadHeader {
        /// Expected message type.
        type_name: &'static str,
        /// The header found.
        header: [u8; 4],
    },
    /// The payload ended inside a field: a fixed-size array is short, or the buffer was cut.
    #[error("{type_name}: payload ends inside field `{field}` ({len} bytes in all)")]
    Truncated {
        /// Expected message type.
        type_name: &'static str,
        /// Path of the field being read, e.g. `raw[1103]`.
        field: String,
        /// Payload length.
        len: usize,
    },
    /// A field holds a value its type does not allow (a bad enum value, bool or UTF-8).
    #[error("{type_name}: field `{field}` is invalid: {reason}")]
    Invalid {
        /// Expected message type.
        type_name: &'static str,
        /// Path of the field.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// Bytes are left over after the message: it is longer than the type allows.
    #[error("{type_name}: {extra} bytes left over after the message (it is not a {type_name}, or an array is too long)")]
    TrailingBytes {
        /// Expected message type.
        type_name: &'static str,
        /// Number of bytes left over.
        extra: usize,
    },
    /// The sender declared another message type in the sample's encoding.
    #[error("expected a {expected}, but the sender declared {found}")]
    WrongType {
        /// Expected message type.
        expected: &'static str,
        /// Type the sender declared.
        found: String,
    },
    /// No message type of this contract has this name.
    #[error("`{0}` is not a message type of this contract")]
    UnknownType(String),
}

/// A message could not be encoded (only possible for values CDR cannot express).
#[derive(Debug, thiserror::Error)]
#[error("{type_name}: cannot encode: {cause}")]
pub struct EncodeError {
    /// Message type.
    pub type_name: &'static str,
    /// What the CDR serializer said.
    pub cause: cdr_encoding::Error,
}

/// Encodes a message as CDR with its encapsulation header.
pub fn encode<M: Message>(message: &M) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(&CDR_LE_HEADER);
    cdr_encoding::to_writer::<M, LittleEndian, _>(&mut out, message)
        .map_err(|cause| EncodeError { type_name: M::TYPE_NAME, cause })?;
    Ok(out)
}

/// Decodes a CDR payload (with header) as message type `M`, validating sizes.
pub fn decode<M: Message>(payload: &[u8]) -> Result<M, DecodeError> {
    let type_name = M::TYPE_NAME;
    let body = body_of(type_name, payload)?;
    let mut de = CdrDeserializer::<LittleEndian>::new(body);
    let message: M = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let field = field_path(M::DEFINITION, &e.path().to_string());
        match e.into_inner() {
            cdr_encoding::Error::Eof => DecodeError::Truncated { type_name, field, len: payload.len() },
            other => DecodeError::Invalid { type_name, field, reason: other.to_string() },
        }
    })?;
    let extra = body.len() - de.bytes_consumed();
    if extra > MAX_TRAILING_PADDING || body[body.len() - extra..].iter().any(|&b| b != 0) {
        return Err(DecodeError::TrailingBytes { type_name, extra });
    }
    message.check().map_err(|e| DecodeError::Invalid { type_name, field: e.field, reason: e.reason })?;
    Ok(message)
}

/// CDR has no field names, so the deserializer reports struct fields by position (`[4][1103]`);
/// the `.msg` definition names them back (`raw[1103]`).
fn field_path(definition: &str, path: &str) -> String {
    let Some(rest) = path.strip_prefix('[') else { return path.to_owned() };
    let Some((index, tail)) = rest.split_once(']') else { return path.to_owned() };
    let name = index
        .parse::<usize>()
        .ok()
        .and_then(|i| crate::msgdef::parse(definition).ok()?.fields.into_iter().nth(i))
        .map(|f| f.name);
    match name {
        Some(name) => format!("{name}{tail}"),
        None => path.to_owned(),
    }
}

fn body_of<'a>(type_name: &'static str, payload: &'a [u8]) -> Result<&'a [u8], DecodeError> {
    let Some((header, body)) = payload.split_first_chunk::<4>() else {
        return Err(DecodeError::TooShort { type_name, len: payload.len() });
    };
    // The last two header bytes are options (XCDR padding hints); only the kind matters.
    if header[0..2] != CDR_LE_HEADER[0..2] {
        return Err(DecodeError::BadHeader { type_name, header: *header });
    }
    Ok(body)
}

//! A parser for the subset of the ROS 2 `.msg` format this contract uses: primitive fields,
//! fixed (`T[N]`) and unbounded (`T[]`) arrays, constants (`uint8 NAME=1`) and comments.
//! The contract test uses it to check each Rust type against its `.msg` file.

/// One field of a `.msg` definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldDef {
    /// Field name.
    pub name: String,
    /// Primitive type name, e.g. `float64`.
    pub primitive: String,
    /// Array shape, if any.
    pub array: ArrayShape,
}

/// Array shape of a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArrayShape {
    /// A single value.
    Scalar,
    /// `T[N]`: exactly N values, no length on the wire.
    Fixed(usize),
    /// `T[]`: a length-prefixed sequence.
    Unbounded,
}

/// A constant of a `.msg` definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConstantDef {
    /// Constant name.
    pub name: String,
    /// Primitive type name.
    pub primitive: String,
    /// Value as written.
    pub value: String,
}

/// A parsed `.msg` definition.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MsgDef {
    /// Fields in wire order.
    pub fields: Vec<FieldDef>,
    /// Constants.
    pub constants: Vec<ConstantDef>,
}

/// A line of a `.msg` file could not be parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("line {line}: {reason}: `{text}`")]
pub struct MsgDefError {
    /// 1-based line number.
    pub line: usize,
    /// The line.
    pub text: String,
    /// What is wrong.
    pub reason: &'static str,
}

/// Primitive types of ROS 2 `.msg` files that this contract may use.
pub const PRIMITIVES: &[&str] = &[
    "bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "uint64", "int64", "float32", "float64",
    "string",
];

/// Parses a `.msg` definition.
pub fn parse(text: &str) -> Result<MsgDef, MsgDefError> {
    let mut def = MsgDef::default();
    for (i, raw_line) in text.lines().enumerate() {
        let line = raw_line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let err = |reason| MsgDefError { line: i + 1, text: raw_line.to_owned(), reason };
        let (ty, rest) = line.split_once(char::is_whitespace).ok_or_else(|| err("expected `type name`"))?;
        let rest = rest.trim();
        let (primitive, array) = match ty.split_once('[') {
            None => (ty, ArrayShape::Scalar),
            Some((p, dims)) => {
                let dims = dims.strip_suffix(']').ok_or_else(|| err("unclosed `[`"))?;
                if dims.is_empty() {
                    (p, ArrayShape::Unbounded)
                } else {
                    let n = dims.parse().map_err(|_| err("array size is not a number"))?;
                    (p, ArrayShape::Fixed(n))
                }
            }
        };
        if !PRIMITIVES.contains(&primitive) {
            return Err(err("not a primitive type"));
        }
        if let Some((name, value)) = rest.split_once('=') {
            def.constants.push(ConstantDef {
                name: name.trim().to_owned(),
                primitive: primitive.to_owned(),
                value: value.trim().to_owned(),
            });
        } else {
            if rest.contains(char::is_whitespace) {
                return Err(err("default values are not supported"));
            }
            def.fields.push(FieldDef { name: rest.to_owned(), primitive: primitive.to_owned(), array });
        }
    }
    Ok(def)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_fields_arrays_and_constants() {
        let def =
            parse("# c\nuint8 MODE_A=1  # x\nfloat64[16] position_rad\nfloat32[] hidden\nstring source\n")
                .unwrap();
        assert_eq!(def.constants[0].name, "MODE_A");
        assert_eq!(def.constants[0].value, "1");
        assert_eq!(def.fields[0].array, ArrayShape::Fixed(16));
        assert_eq!(def.fields[1].array, ArrayShape::Unbounded);
        assert_eq!(def.fields[2].primitive, "string");
    }

    #[test]
    fn rejects_nested_types_with_the_line() {
        let e = parse("uint8 a\ngeometry_msgs/Pose pose\n").unwrap_err();
        assert_eq!(e.line, 2);
    }
}

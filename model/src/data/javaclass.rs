//! The string constants of a Java class file (JVMS §4.4), enough to read the material library
//! that Sweet Home 3D's OBJ loader keeps as one string. Written here: it is one walk over the
//! constant pool, smaller than any class-file crate's API around it.

/// Every `CONSTANT_Utf8` of a class file, in pool order (modified UTF-8 read as UTF-8, lossily:
/// only an embedded NUL or a character outside the BMP would read differently). Errors: not a
/// class file, or a pool cut short or with an unknown tag.
pub fn utf8_constants(bytes: &[u8]) -> Result<Vec<String>, String> {
    let u2 = |i: usize| -> Result<usize, String> {
        bytes
            .get(i..i + 2)
            .map(|b| usize::from(u16::from_be_bytes([b[0], b[1]])))
            .ok_or_else(|| format!("cut short at byte {i}"))
    };
    if bytes.get(..4) != Some(&[0xca, 0xfe, 0xba, 0xbe][..]) {
        return Err("not a Java class file (no 0xCAFEBABE)".into());
    }
    let count = u2(8)?;
    let mut out = Vec::new();
    let (mut i, mut slot) = (10usize, 1usize);
    while slot < count {
        let tag =
            *bytes.get(i).ok_or_else(|| format!("constant pool cut short at entry {slot}"))?;
        let (size, slots) = match tag {
            1 => {
                let len = u2(i + 1)?;
                let s = bytes
                    .get(i + 3..i + 3 + len)
                    .ok_or_else(|| format!("string constant {slot} cut short"))?;
                out.push(String::from_utf8_lossy(s).into_owned());
                (3 + len, 1)
            }
            7 | 8 | 16 | 19 | 20 => (3, 1),
            15 => (4, 1),
            3 | 4 | 9 | 10 | 11 | 12 | 17 | 18 => (5, 1),
            // Long and Double take two pool slots (JVMS §4.4.5).
            5 | 6 => (9, 2),
            t => return Err(format!("unknown constant-pool tag {t} at entry {slot}")),
        };
        i += size;
        slot += slots;
    }
    Ok(out)
}

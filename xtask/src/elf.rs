//! Just enough ELF32 reading to report a firmware's section sizes and how much of it is talus-core.

use anyhow::{Context, Result, bail};

/// Section sizes in bytes.
pub struct Sizes {
    pub text: u64,
    pub rodata: u64,
    pub data: u64,
    pub bss: u64,
    /// Sum of the sizes of function symbols whose (mangled) name mentions talus_core.
    pub core_text: u64,
}

fn u16le(b: &[u8], at: usize) -> Result<u16> {
    Ok(u16::from_le_bytes(b.get(at..at + 2).context("truncated ELF")?.try_into()?))
}
fn u32le(b: &[u8], at: usize) -> Result<u32> {
    Ok(u32::from_le_bytes(b.get(at..at + 4).context("truncated ELF")?.try_into()?))
}

pub fn sizes(b: &[u8]) -> Result<Sizes> {
    if b.get(..4) != Some(b"\x7fELF") || b.get(4) != Some(&1) || b.get(5) != Some(&1) {
        bail!("not a little-endian ELF32 file");
    }
    let shoff = u32le(b, 0x20)? as usize;
    let shentsize = u16le(b, 0x2e)? as usize;
    let shnum = u16le(b, 0x30)? as usize;
    let shstrndx = u16le(b, 0x32)? as usize;
    let sh = |i: usize, field: usize| u32le(b, shoff + i * shentsize + field);
    let strtab_off = sh(shstrndx, 0x10)? as usize;
    let name_at = |off: usize, at: usize| -> String {
        let s = &b[(off + at).min(b.len())..];
        String::from_utf8_lossy(&s[..s.iter().position(|&c| c == 0).unwrap_or(s.len())]).into_owned()
    };
    let mut out = Sizes { text: 0, rodata: 0, data: 0, bss: 0, core_text: 0 };
    let mut symtab = None;
    for i in 0..shnum {
        let name = name_at(strtab_off, sh(i, 0)? as usize);
        let size = u64::from(sh(i, 0x14)?);
        match name.as_str() {
            ".text" => out.text += size,
            ".rodata" => out.rodata += size,
            ".data" => out.data += size,
            ".bss" => out.bss += size,
            _ => {}
        }
        if sh(i, 0x04)? == 2 {
            symtab = Some((sh(i, 0x10)? as usize, sh(i, 0x14)? as usize, sh(i, 0x18)? as usize));
        }
    }
    if let Some((off, size, link)) = symtab {
        let str_off = sh(link, 0x10)? as usize;
        for k in 0..size / 16 {
            let at = off + k * 16;
            let info = *b.get(at + 12).context("truncated symbol table")?;
            if info & 0xf != 2 {
                continue; // not a function
            }
            let name = name_at(str_off, u32le(b, at)? as usize);
            if name.contains("talus_core") {
                out.core_text += u64::from(u32le(b, at + 8)?);
            }
        }
    }
    Ok(out)
}

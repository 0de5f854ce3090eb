//! Reads an MCAP file with the Rust `mcap` crate and prints, one line each:
//! `summary <chunks> <messages> <channels> <schemas> <attachments> <metadata>`,
//! `channel <id>\t<topic>\t<message_encoding>\t<schema name>\t<schema encoding>\t<schema bytes>`,
//! `attachment <name>\t<media type>\t<bytes>`, `metadata <name>\t<key=value;...>`,
//! `message <topic>\t<sequence>\t<log_time>\t<publish_time>\t<bytes>\t<crc32 hex>`.
use std::collections::BTreeMap;
use std::env;
use std::fs;
use std::io::{self, BufWriter, Write};
use std::process::ExitCode;

fn crc32(data: &[u8]) -> u32 {
    let mut table = [0u32; 256];
    for i in 0..256u32 {
        let mut c = i;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
        table[i as usize] = c;
    }
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc = table[((crc ^ b as u32) & 0xFF) as usize] ^ (crc >> 8);
    }
    crc ^ 0xFFFF_FFFF
}

fn run(path: &str) -> Result<(), String> {
    let buf = fs::read(path).map_err(|e| format!("{path}: {e}"))?;
    let summary = mcap::Summary::read(&buf)
        .map_err(|e| format!("summary: {e}"))?
        .ok_or("no summary section")?;
    let stats = summary.stats.as_ref().ok_or("no statistics record")?;
    let out = io::stdout();
    let mut out = BufWriter::new(out.lock());
    let w = |out: &mut BufWriter<_>, s: String| writeln!(out, "{s}").map_err(|e| e.to_string());
    w(&mut out, format!(
        "summary {} {} {} {} {} {}",
        summary.chunk_indexes.len(),
        stats.message_count,
        summary.channels.len(),
        summary.schemas.len(),
        summary.attachment_indexes.len(),
        summary.metadata_indexes.len()
    ))?;
    let channels: BTreeMap<_, _> = summary.channels.iter().collect();
    for (id, ch) in channels {
        let (name, enc, len) = match &ch.schema {
            Some(s) => (s.name.clone(), s.encoding.clone(), s.data.len()),
            None => (String::new(), String::new(), 0),
        };
        w(&mut out, format!("channel {id}\t{}\t{}\t{name}\t{enc}\t{len}", ch.topic, ch.message_encoding))?;
    }
    for idx in &summary.attachment_indexes {
        let att = mcap::read::attachment(&buf, idx).map_err(|e| format!("attachment: {e}"))?;
        w(&mut out, format!("attachment {}\t{}\t{}", att.name, att.media_type, att.data.len()))?;
    }
    for idx in &summary.metadata_indexes {
        let md = mcap::read::metadata(&buf, idx).map_err(|e| format!("metadata: {e}"))?;
        let kv: Vec<String> = md.metadata.iter().map(|(k, v)| format!("{k}={v}")).collect();
        w(&mut out, format!("metadata {}\t{}", md.name, kv.join(";")))?;
    }
    for msg in mcap::MessageStream::new(&buf).map_err(|e| format!("stream: {e}"))? {
        let msg = msg.map_err(|e| format!("message: {e}"))?;
        w(&mut out, format!(
            "message {}\t{}\t{}\t{}\t{}\t{:08x}",
            msg.channel.topic, msg.sequence, msg.log_time, msg.publish_time, msg.data.len(), crc32(&msg.data)
        ))?;
    }
    out.flush().map_err(|e| e.to_string())
}

fn main() -> ExitCode {
    let args: Vec<String> = env::args().skip(1).collect();
    if args.len() != 1 {
        eprintln!("usage: mcap_reader_rs FILE.mcap");
        return ExitCode::from(2);
    }
    match run(&args[0]) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mcap_reader_rs: {e}");
            ExitCode::FAILURE
        }
    }
}

//! The key expressions of a cell. Everything a watcher may read is one chunk below
//! `r4/<cell>/` (so an access-control rule on `r4/<cell>/*` covers it and nothing else);
//! what changes the stack is below `r4/<cell>/control/`, which that rule does not cover.

use crate::RemoteError;

/// A cell's name: a single key-expression chunk (no `/`, `*`, `$`, `?`, `#`).
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Cell(String);

impl Cell {
    pub const MAX_LEN: usize = 64;

    pub fn new(name: &str) -> Result<Cell, RemoteError> {
        let ok = !name.is_empty()
            && name.len() <= Self::MAX_LEN
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
        if ok {
            Ok(Cell(name.to_string()))
        } else {
            Err(RemoteError::BadCell(name.to_string()))
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for Cell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::str::FromStr for Cell {
    type Err = RemoteError;
    fn from_str(s: &str) -> Result<Cell, RemoteError> {
        Cell::new(s)
    }
}

/// The keys of one cell.
#[derive(Clone, Debug)]
pub struct Keys {
    cell: Cell,
}

impl Keys {
    pub fn new(cell: &Cell) -> Keys {
        Keys { cell: cell.clone() }
    }

    pub fn cell(&self) -> &Cell {
        &self.cell
    }

    fn key(&self, leaf: &str) -> String {
        format!("r4/{}/{leaf}", self.cell)
    }

    /// The driver's tick log, packed ([`crate::wire::pack_tick_log`]), one message per sample.
    pub fn tick_log(&self) -> String {
        self.key("ticklog")
    }
    /// The generator's references, as many per message as one drain found.
    pub fn reference(&self) -> String {
        self.key("reference")
    }
    pub fn driver_status(&self) -> String {
        self.key("driver_status")
    }
    pub fn logger_status(&self) -> String {
        self.key("logger_status")
    }
    /// Live gain changes of every controller (ParamEvent).
    pub fn events(&self) -> String {
        self.key("events")
    }
    /// The bridge's own status (JSON), about once a second.
    pub fn bridge(&self) -> String {
        self.key("bridge")
    }
    /// Queryable: `r4 schema --json` of the stack, plus the keys and their type names.
    pub fn schema(&self) -> String {
        self.key("schema")
    }
    /// The bridge's liveliness token: present while the bridge is reachable.
    pub fn alive(&self) -> String {
        self.key("alive")
    }
    /// What a watcher may read: every key above (one chunk below the cell).
    pub fn watch_all(&self) -> String {
        self.key("*")
    }
    /// Queryable: the driver's control requests (ControlRequest in, ControlResponse out).
    pub fn control(&self) -> String {
        self.key("control/driver")
    }
    /// Queryable: controller `name`'s parameter requests (ParamRequest in, ParamResponse out).
    pub fn params(&self, name: &str) -> String {
        self.key(&format!("control/params/{name}"))
    }
    /// Every control key of the cell (for access control).
    pub fn control_all(&self) -> String {
        self.key("control/**")
    }
    /// The params queryable's own declaration: one per bridge, any controller.
    pub fn params_any(&self) -> String {
        self.key("control/params/*")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cell_is_one_key_chunk() {
        assert!(Cell::new("cell-1_a").is_ok());
        for bad in ["", "a/b", "a*", "$x", "a b", "é", &"x".repeat(65)] {
            let e = Cell::new(bad).unwrap_err().to_string();
            assert!(e.contains("not a valid cell name"), "{e}");
        }
        let k = Keys::new(&Cell::new("c1").unwrap());
        assert_eq!(k.tick_log(), "r4/c1/ticklog");
        assert_eq!(k.control(), "r4/c1/control/driver");
        assert_eq!(k.params("adaptive"), "r4/c1/control/params/adaptive");
    }
}

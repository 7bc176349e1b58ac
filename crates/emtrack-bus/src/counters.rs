//! Counter boards: a process's counters in shared memory that outlives the process.
//!
//! The launcher reconciles a run from counts each process keeps of its own work (frames sent,
//! received, missed, measurements published, ...). A status published once a second is up to a
//! second stale, and a process killed with SIGKILL publishes no final one, so those counts cannot
//! come from the status alone. Instead each process writes its counters, as it works, into an
//! iceoryx2 blackboard `<ns>/<process>/counters/<incarnation>` that the launcher *creates* (so it
//! belongs to the launcher, not to the process, and survives the process's death) and reads when
//! the process has exited: its last values are then exact, however the process ended.
//!
//! One board per incarnation (`incarnation` is `EMTRACK_RESTART`: 0, then 1 after the first
//! restart, ...): a blackboard value has one writer handle at a time, and iceoryx2 0.10 does not
//! release the handles of a writer that died, so a restarted process could not write its
//! predecessor's board.
//!
//! Layout: key `u32`; keys `0..COUNTER_SLOTS` hold a [`Counter`] each (name and value), key
//! [`HEADER_KEY`] a [`CounterBoardHeader`] (the writer's pid, how many slots are in use, when
//! they were written). A process writes a counter *before* the effect it counts (a frame is
//! counted sent before it is sent), so a kill between the two can only make the producer's count
//! higher than what its consumer saw, never lower: the difference is a loss the launcher
//! attributes to the kill. A process started without a launcher finds no board and keeps its
//! counters in its status only.

use std::cell::RefCell;
use std::collections::BTreeMap;

use emtrack_msgs::{Counter, CounterBoardHeader, VERSION, fixed_str, str_of};
use iceoryx2::node::Node;
use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::port::writer::{EntryHandleMut, Writer};
use iceoryx2::prelude::ServiceName;
use iceoryx2::service::builder::blackboard::BlackboardOpenError;
use iceoryx2::service::port_factory::blackboard::PortFactory;

use crate::Ipc;
use crate::config::monotonic_ns;
use crate::error::{Error, Result};
use crate::names::Names;

/// Counter slots on a board (keys `0..COUNTER_SLOTS`).
pub const COUNTER_SLOTS: u32 = emtrack_msgs::counters::BOARD_SLOTS as u32;

/// Key of the [`CounterBoardHeader`].
pub const HEADER_KEY: u32 = u32::MAX;

const EMPTY: Counter = Counter {
    name: [0; 24],
    value: 0,
};

/// The writing side, held by the process whose counters it holds.
pub struct CounterBoard {
    // Handles before the writer and the writer before the service: fields drop in order.
    slots: Vec<EntryHandleMut<Ipc, u32, Counter>>,
    header: EntryHandleMut<Ipc, u32, CounterBoardHeader>,
    written: RefCell<Vec<Counter>>,
    pid: u32,
    _writer: Writer<Ipc, u32>,
    _service: PortFactory<Ipc, u32>,
}

impl std::fmt::Debug for CounterBoard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CounterBoard")
            .field("pid", &self.pid)
            .finish_non_exhaustive()
    }
}

impl CounterBoard {
    /// Opens the board the launcher created for this `incarnation` of `process`; `None` if
    /// there is none (the process was started on its own).
    pub fn open(
        node: &Node<Ipc>,
        names: &Names,
        process: &str,
        incarnation: u64,
    ) -> Result<Option<Self>> {
        let name = names.counters(process, incarnation)?;
        let service = match node
            .service_builder(&name)
            .blackboard_opener::<u32>()
            .open()
        {
            Ok(s) => s,
            Err(BlackboardOpenError::DoesNotExist) => return Ok(None),
            Err(e) => return Err(Error::iox(format!("opening the counter board {name}"), e)),
        };
        let writer = service
            .writer_builder()
            .create()
            .map_err(|e| Error::iox(format!("writer on {name}"), e))?;
        let entry = |key: u32| {
            writer
                .entry::<Counter>(&key)
                .map_err(|e| Error::iox(format!("counter slot {key} of {name}"), e))
        };
        let slots = (0..COUNTER_SLOTS).map(entry).collect::<Result<Vec<_>>>()?;
        let header = writer
            .entry::<CounterBoardHeader>(&HEADER_KEY)
            .map_err(|e| Error::iox(format!("header of {name}"), e))?;
        let board = Self {
            slots,
            header,
            written: RefCell::new(vec![EMPTY; COUNTER_SLOTS as usize]),
            pid: std::process::id(),
            _writer: writer,
            _service: service,
        };
        // Claim the board before anything is counted: the launcher takes only a claimed
        // board's counts for this incarnation's.
        board.write([]);
        Ok(Some(board))
    }

    /// Writes `counters` (at most [`COUNTER_SLOTS`]; extra ones are dropped): the slots whose
    /// value changed, then the header.
    pub fn write<'n>(&self, counters: impl IntoIterator<Item = (&'n str, u64)>) {
        let mut written = self.written.borrow_mut();
        let mut n = 0;
        for (i, (name, value)) in counters
            .into_iter()
            .take(COUNTER_SLOTS as usize)
            .enumerate()
        {
            let slot = Counter {
                name: fixed_str(name),
                value,
            };
            if written[i] != slot {
                self.slots[i].update_with_copy(slot);
                written[i] = slot;
            }
            n = i + 1;
        }
        for i in n..written.len() {
            if written[i] != EMPTY {
                self.slots[i].update_with_copy(EMPTY);
                written[i] = EMPTY;
            }
        }
        self.header.update_with_copy(CounterBoardHeader {
            version: VERSION,
            pid: self.pid,
            counter_count: n as u32,
            reserved: 0,
            updated_ns: monotonic_ns(),
        });
    }
}

/// What a board held when it was read.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BoardSnapshot {
    /// The writer's pid (0: no process has written it).
    pub pid: u32,
    /// When it was last written (CLOCK_MONOTONIC), ns.
    pub updated_ns: u64,
    /// The counters by name.
    pub counters: BTreeMap<String, u64>,
}

impl BoardSnapshot {
    /// Counter `name`, 0 if absent.
    pub fn get(&self, name: &str) -> u64 {
        self.counters.get(name).copied().unwrap_or(0)
    }
}

/// The reading side: the launcher creates a board before it starts each incarnation of a
/// process, and keeps it until the next one starts.
pub struct CounterBoardView {
    slots: Vec<EntryHandle<Ipc, u32, Counter>>,
    header: EntryHandle<Ipc, u32, CounterBoardHeader>,
    _reader: Reader<Ipc, u32>,
    _service: PortFactory<Ipc, u32>,
}

impl std::fmt::Debug for CounterBoardView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CounterBoardView").finish_non_exhaustive()
    }
}

impl CounterBoardView {
    /// Creates the board of this `incarnation` of `process` (or opens it, if a board of that
    /// name exists already on this bus: its header's pid tells whose counters it holds).
    pub fn create(
        node: &Node<Ipc>,
        names: &Names,
        process: &str,
        incarnation: u64,
    ) -> Result<Self> {
        let name = names.counters(process, incarnation)?;
        let service = create_board(node, &name)?;
        let reader = service
            .reader_builder()
            .create()
            .map_err(|e| Error::iox(format!("reader on {name}"), e))?;
        let entry = |key: u32| {
            reader
                .entry::<Counter>(&key)
                .map_err(|e| Error::iox(format!("counter slot {key} of {name}"), e))
        };
        let slots = (0..COUNTER_SLOTS).map(entry).collect::<Result<Vec<_>>>()?;
        let header = reader
            .entry::<CounterBoardHeader>(&HEADER_KEY)
            .map_err(|e| Error::iox(format!("header of {name}"), e))?;
        Ok(Self {
            slots,
            header,
            _reader: reader,
            _service: service,
        })
    }

    /// The board's current content.
    pub fn snapshot(&self) -> BoardSnapshot {
        let header = *self.header.get();
        let counters = self
            .slots
            .iter()
            .take(header.counter_count.min(COUNTER_SLOTS) as usize)
            .map(|slot| {
                let c = *slot.get();
                (str_of(&c.name), c.value)
            })
            .filter(|(name, _)| !name.is_empty())
            .collect();
        BoardSnapshot {
            pid: header.pid,
            updated_ns: header.updated_ns,
            counters,
        }
    }
}

fn create_board(node: &Node<Ipc>, name: &ServiceName) -> Result<PortFactory<Ipc, u32>> {
    let mut creator = node
        .service_builder(name)
        .blackboard_creator::<u32>()
        .max_readers(4)
        .max_nodes(8)
        .add::<CounterBoardHeader>(HEADER_KEY, CounterBoardHeader::default());
    for key in 0..COUNTER_SLOTS {
        creator = creator.add::<Counter>(key, EMPTY);
    }
    match creator.create() {
        Ok(s) => Ok(s),
        Err(create_error) => node
            .service_builder(name)
            .blackboard_opener::<u32>()
            .open()
            .map_err(|e| {
                Error::iox(
                    format!("counter board {name}"),
                    format!("{create_error:?}, then {e:?}"),
                )
            }),
    }
}

"""
Where a run's CPU goes: per process and per kind of thread, from /proc (Linux).

``ThreadSampler(root_pid)`` snapshots every thread of ``root_pid`` and its descendants:
CPU time (user + system) and voluntary context switches (each one a sleep and a wake-up).
Two snapshots give, per process (named by its ``srrc_ros`` module) and per kind of thread,
the CPU and the wake-ups over the window; divided by the samples of the window they are the
per-sample figures of the benchmark (docs/architecture.md §5). Thread kinds: ``executor``
(the main thread: rclpy's executor runs the callbacks there), ``dds listener`` (Fast DDS's
shared-memory receive threads, ``dds.shm.*``), ``dds events`` (its timed-event thread,
``dds.ev.*``: heartbeats, acknowledgements), ``other`` (rclpy's timer thread and the rest).
"""

import os

CLOCK_TICKS = os.sysconf('SC_CLK_TCK')


def thread_kind(pid: int, tid: int, name: str) -> str:
    """The kind of a thread (module docstring) from its id and its name."""
    if tid == pid:
        return 'executor'
    if name.startswith('dds.shm.') and name != 'dds.shm.wdog':
        return 'dds listener'
    if name.startswith('dds.ev.'):
        return 'dds events'
    return 'other'


def process_label(pid: int) -> str:
    """The node module a process runs (``drive``, ``recorder``, ...), else its command."""
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as stream:
            words = [w.decode(errors='replace') for w in stream.read().split(b'\0') if w]
    except OSError:
        return str(pid)
    for word in words:
        if word.startswith('srrc_ros.'):
            return word.rsplit('.', 1)[-1]
    return ' '.join(words)[-40:]


def descendants(root: int) -> list:
    """``root`` and every process below it (from /proc/<pid>/stat parent ids)."""
    parents = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as stream:
                parents[int(entry)] = int(stream.read().rsplit(')', 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
    found, frontier = [root], [root]
    while frontier:
        frontier = [pid for pid, parent in parents.items() if parent in frontier]
        found += frontier
    return found


def thread_times(pid: int) -> dict:
    """``{tid: (kind, cpu seconds, voluntary context switches)}`` of one process."""
    threads = {}
    try:
        tids = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return threads
    for entry in tids:
        base = f'/proc/{pid}/task/{entry}'
        try:
            with open(f'{base}/stat') as stream:
                stat = stream.read()
            with open(f'{base}/status') as stream:
                status = stream.read()
        except OSError:
            continue
        name = stat[stat.index('(') + 1:stat.rindex(')')]
        fields = stat.rsplit(')', 1)[1].split()
        switches = int(status.split('voluntary_ctxt_switches:')[1].split()[0])
        tid = int(entry)
        threads[tid] = (thread_kind(pid, tid, name),
                        (int(fields[11]) + int(fields[12])) / CLOCK_TICKS, switches)
    return threads


class ThreadSampler:
    """Two snapshots of a process tree's threads; ``difference()`` between them."""

    def __init__(self, root_pid: int) -> None:
        self.root = root_pid
        self.first = None
        self.labels = {}

    def snapshot(self) -> dict:
        """``{pid: {tid: (kind, cpu s, switches)}}`` of the tree now."""
        tree = {}
        for pid in descendants(self.root):
            self.labels.setdefault(pid, process_label(pid))
            tree[pid] = thread_times(pid)
        return tree

    def start(self) -> None:
        """Take the first snapshot."""
        self.first = self.snapshot()

    def difference(self) -> dict:
        """
        ``{process label: {kind: {'cpu_s', 'wakeups', 'threads'}}}`` since ``start()``.

        Only processes present in both snapshots count; a thread born in between counts from
        zero. Labels shared by several processes get the pid appended.
        """
        second = self.snapshot()
        names = [self.labels[pid] for pid in second if pid in self.first]
        result = {}
        for pid, threads in second.items():
            if pid not in self.first:
                continue
            label = self.labels[pid]
            if names.count(label) > 1:
                label = f'{label} ({pid})'
            kinds = result.setdefault(label, {})
            for tid, (kind, cpu, switches) in threads.items():
                _, cpu0, switches0 = self.first[pid].get(tid, (kind, 0.0, 0))
                entry = kinds.setdefault(kind, {'cpu_s': 0.0, 'wakeups': 0, 'threads': 0})
                entry['cpu_s'] += cpu - cpu0
                entry['wakeups'] += switches - switches0
                entry['threads'] += 1
        return result

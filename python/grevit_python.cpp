// The grevit Python module (pybind11): the packing environment with the Gymnasium API, a vectorised
// form stepped in C++, the heuristics and planners as policies, the sequence generators and
// readers. A thin layer: episodes are bpp::Environment, policies are the PlacementPolicy objects
// that `grevit eval` builds from the same names and settings (examples/grevit/policies.h), so a
// policy played here places exactly as it does there. python/grevit/__init__.py adds the
// observation and action spaces and the planner shortcuts.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <array>
#include <atomic>
#include <limits>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include "bpp/agent/agent.h"
#include "bpp/environment.h"
#include "bpp/error.h"
#include "bpp/heuristics.h"
#include "bpp/items.h"
#include "bpp/policy.h"
#include "bpp/rng.h"
#include "bpp/sequences.h"
#include "flags.h"
#include "millimetres.h"
#include "policies.h"

namespace py = pybind11;

namespace grevit::python {

using bpp::Bin;
using bpp::Block;

namespace {

Bin bin_of(const std::array<int, 3>& b, const std::string& stability = "zhao") {
  const Bin bin{b[0], b[1], b[2], bpp::parse_stability(stability)};
  bpp::validate_bin(bin);
  return bin;
}

std::string block_text(const Block& b) {
  return "(" + std::to_string(b.x) + ", " + std::to_string(b.y) + ", " + std::to_string(b.z) + ")";
}

// Sequences go to Python as lists of (a, b, c) tuples, (a, b, c, density) for a block whose
// density is not 1. A set has few distinct blocks (64 in the paper's), so one conversion shares a
// tuple per distinct block of density 1: smaller, faster to build, and a replay that converts the
// set back into an environment reads the same few objects.
class BlockTuples {
 public:
  py::list sequence(const std::vector<Block>& seq) {
    py::list out(seq.size());
    for (size_t i = 0; i < seq.size(); ++i) {
      const Block& b = seq[i];
      if (b.density != 1.0) {
        PyList_SET_ITEM(out.ptr(), static_cast<Py_ssize_t>(i), py::make_tuple(b.x, b.y, b.z, b.density).release().ptr());
        continue;
      }
      py::object& t = tuples_[b.x | b.y << 8 | b.z << 16];  // sides are 1..255
      if (!t) t = py::make_tuple(b.x, b.y, b.z);
      PyList_SET_ITEM(out.ptr(), static_cast<Py_ssize_t>(i), t.inc_ref().ptr());
    }
    return out;
  }
  py::list set(const bpp::SequenceSet& set) {
    py::list out(set.size());
    for (size_t i = 0; i < set.size(); ++i)
      PyList_SET_ITEM(out.ptr(), static_cast<Py_ssize_t>(i), sequence(set[i]).release().ptr());
    return out;
  }

 private:
  std::unordered_map<int, py::object> tuples_;
};

py::list to_py(const std::vector<Block>& seq) { return BlockTuples().sequence(seq); }
py::list to_py(const bpp::SequenceSet& set) { return BlockTuples().set(set); }

// The three sides of a tuple or list of three Python ints, read directly (the common case: a
// replay converts every block of its sequences); false for anything else.
bool read_int_triple(py::handle h, std::array<int, 3>& t) {
  PyObject* o = h.ptr();
  if (!(PyTuple_CheckExact(o) || PyList_CheckExact(o)) || PySequence_Fast_GET_SIZE(o) != 3) return false;
  PyObject** items = PySequence_Fast_ITEMS(o);
  for (int k = 0; k < 3; ++k) {
    if (!PyLong_CheckExact(items[k])) return false;
    int overflow = 0;
    const long v = PyLong_AsLongAndOverflow(items[k], &overflow);
    if (overflow || v < std::numeric_limits<int>::min() || v > std::numeric_limits<int>::max()) return false;
    t[static_cast<size_t>(k)] = static_cast<int>(v);
  }
  return true;
}

// A block of an explicit sequence: (a, b, c) sides that fit the bin in an allowed orientation, or
// (a, b, c, density) with a positive density. `where` names it in an error message: built only
// then, since this runs for every block.
template <typename Where>
Block checked_block(py::handle h, const Bin& bin, int orientations, const Where& where) {
  std::array<int, 3> t{};
  double density = 1.0;
  if (!read_int_triple(h, t)) {
    const auto bad = [&] {
      return bpp::InputError(where() + ": expected a block (a, b, c) of three integers or (a, b, c, density), got " +
                             std::string(py::repr(h)).substr(0, 200));
    };
    try {
      if (py::isinstance<py::sequence>(h) && !py::isinstance<py::str>(h) && py::len(h) == 4) {
        const py::tuple four = py::tuple(py::reinterpret_borrow<py::object>(h));  // a copy: nothing can change it
        t = {four[0].cast<int>(), four[1].cast<int>(), four[2].cast<int>()};
        if (!py::isinstance<py::float_>(four[3]) && !py::isinstance<py::int_>(four[3])) throw bad();
        density = four[3].cast<double>();
        if (!(std::isfinite(density) && density > 0))
          throw bpp::InputError(where() + ": density " + std::string(py::repr(four[3])).substr(0, 40) +
                                ": expected a positive number");
      } else {
        t = h.cast<std::array<int, 3>>();
      }
    } catch (const py::cast_error&) {
      throw bad();
    }
  }
  const Block b{t[0], t[1], t[2], density};
  const int min_side = std::min({bin.X, bin.Y, bin.Z});
  if (b.x >= 1 && b.y >= 1 && b.z >= 1 && std::max({b.x, b.y, b.z}) <= min_side) return b;  // fits every way
  for (int o = 0; o < orientations; ++o) {
    const bpp::Dims d = bpp::oriented(b, o);
    if (b.x >= 1 && b.y >= 1 && b.z >= 1 && d.w <= bin.X && d.l <= bin.Y && d.h <= bin.Z) return b;
  }
  throw bpp::InputError(where() + ": block " + block_text(b) + " fits the " + bpp::to_string(bin) + " bin in none of its " +
                        std::to_string(orientations) + " orientations");
}

// Blocks already checked, by tuple object: sequences from read_sequences share one tuple per
// distinct block (BlockTuples), so most of a set's blocks are found here. Only exact tuples of
// three exact ints are kept (nothing in them can change), each with a reference, so an entry's
// address is never reused by another object.
class CheckedTuples {
 public:
  const Block* find(PyObject* t) const {
    const Entry& e = entries_[slot(t)];
    return e.tuple.ptr() == t ? &e.block : nullptr;
  }
  void add(PyObject* t, const Block& b) {
    if (!PyTuple_CheckExact(t) || PyTuple_GET_SIZE(t) != 3) return;
    for (Py_ssize_t k = 0; k < 3; ++k)
      if (!PyLong_CheckExact(PyTuple_GET_ITEM(t, k))) return;
    Entry& e = entries_[slot(t)];
    e.tuple = py::reinterpret_borrow<py::object>(t);
    e.block = b;
  }

 private:
  struct Entry {
    py::object tuple;
    Block block;
  };
  static size_t slot(PyObject* t) { return (reinterpret_cast<uintptr_t>(t) >> 4) % kEntries; }
  static constexpr size_t kEntries = 127;
  std::array<Entry, kEntries> entries_{};
};

// An explicit sequence of blocks; `where` (a callable giving its name) is called only for an
// error. With `checked`, blocks are looked up there first and added to it.
template <typename Where>
std::vector<Block> checked_blocks(py::handle seq, const Bin& bin, int orientations, const Where& where,
                                  CheckedTuples* checked = nullptr) {
  std::vector<Block> out;
  const auto block_where = [&](size_t i) { return [&where, i] { return where() + "[" + std::to_string(i) + "]"; }; };
  const py::object held = py::reinterpret_borrow<py::object>(seq);
  PyObject* o = seq.ptr();
  if (PyList_CheckExact(o) || PyTuple_CheckExact(o)) {  // read in place (a replay converts thousands of blocks)
    // A block that is not three exact ints is converted by Python code (its sides' __index__),
    // which may change the list being read: each such block is held while it is converted and the
    // list's size is checked before every read and at the end.
    const Py_ssize_t n = PySequence_Fast_GET_SIZE(o);
    const auto check_size = [&] {
      if (PySequence_Fast_GET_SIZE(o) != n)
        throw bpp::InputError(where() + ": changed while it was read (" + std::to_string(n) + " blocks, then " +
                              std::to_string(PySequence_Fast_GET_SIZE(o)) + ")");
    };
    out.reserve(static_cast<size_t>(n));
    for (Py_ssize_t i = 0; i < n; ++i) {
      check_size();
      PyObject* item = PySequence_Fast_GET_ITEM(o, i);
      if (const Block* known = checked ? checked->find(item) : nullptr) {
        out.push_back(*known);
        continue;
      }
      const py::object held_item = py::reinterpret_borrow<py::object>(item);
      out.push_back(checked_block(item, bin, orientations, block_where(static_cast<size_t>(i))));
      if (checked) checked->add(item, out.back());
    }
    check_size();
  } else {
    size_t i = 0;
    for (py::handle b : seq) out.push_back(checked_block(b, bin, orientations, block_where(i++)));
  }
  if (out.empty()) throw bpp::InputError(where() + ": an empty sequence");
  return out;
}

std::vector<Block> checked_sequence(py::handle seq, const Bin& bin, int orientations, const std::string& where) {
  return checked_blocks(seq, bin, orientations, [&where] { return where; });
}

bool looks_like_block(py::handle h) {
  return py::len(h) == 3 && py::isinstance<py::int_>(h[py::int_(0)]);
}

}  // namespace

// Where an environment's episodes come from. Episode k of seed s is episode(s, k).
// A new kind of `items` is a subclass and a branch in make_item_source(); nothing else in the
// environment changes.
class ItemSource {
 public:
  virtual ~ItemSource() = default;
  virtual std::vector<Block> episode(uint64_t seed, uint64_t index) const = 0;
  virtual std::string describe() const = 0;
};

namespace {

// An item distribution (bpp/items.h): a built-in generator name or an items JSON file. Episode k
// is the sequence of seed bpp::sequence_seed(s, k), the same sequence that `grevit gen --data
// NAME --seed s` (or `--items FILE`) writes as its sequence k.
class DistributionItems : public ItemSource {
 public:
  DistributionItems(bpp::ItemDistribution d, const Bin& bin, int orientations) : items_(std::move(d)), bin_(bin) {
    items_.validate_for(bin, orientations);
  }
  std::vector<Block> episode(uint64_t seed, uint64_t index) const override {
    return items_.sequence(bin_, bpp::sequence_seed(seed, index));
  }
  std::string describe() const override { return items_.label(); }

 private:
  bpp::ItemDistribution items_;
  Bin bin_;
};

// Given sequences: episode k plays sequence k mod n (one sequence: every episode plays it).
class FixedItems : public ItemSource {
 public:
  explicit FixedItems(bpp::SequenceSet set) : set_(std::move(set)) {}
  std::vector<Block> episode(uint64_t, uint64_t index) const override { return set_[index % set_.size()]; }
  std::string describe() const override { return std::to_string(set_.size()) + " given sequence(s)"; }

 private:
  bpp::SequenceSet set_;
};

std::shared_ptr<ItemSource> make_item_source(py::handle items, const Bin& bin, int orientations) {
  if (py::isinstance<py::str>(items)) {
    const std::string name = items.cast<std::string>();
    if (name.size() > 5 && name.substr(name.size() - 5) == ".json")
      return std::make_shared<DistributionItems>(bpp::ItemDistribution::read_file(name), bin, orientations);
    bpp::Dataset d;
    try {
      d = bpp::parse_dataset(name);
    } catch (const bpp::InputError&) {
      throw bpp::InputError("items '" + name + "': expected a generator name (random, cut1, cut2), an items file "
                            "(*.json), a list of blocks [(a, b, c), ...] or a list of such sequences");
    }
    return std::make_shared<DistributionItems>(bpp::ItemDistribution::builtin(d), bin, orientations);
  }
  // Read from a tuple copy: the conversion may run Python code (a block's __index__) that changes
  // the list passed; the copy holds every sequence of it.
  py::tuple all;
  if (py::isinstance<py::sequence>(items)) {
    all = py::reinterpret_steal<py::tuple>(PySequence_Tuple(items.ptr()));
    if (!all) throw py::error_already_set();
  }
  if (all.size() == 0)
    throw bpp::InputError("items: expected a generator name (random, cut1, cut2), an items file (*.json), a list of "
                          "blocks [(a, b, c), ...] "
                          "or a list of such sequences, got " + std::string(py::repr(items)));
  bpp::SequenceSet set;
  if (looks_like_block(all[0])) {
    set.push_back(checked_sequence(all, bin, orientations, "items"));
  } else {
    set.reserve(all.size());
    CheckedTuples checked;
    for (size_t i = 0; i < all.size(); ++i)
      set.push_back(checked_blocks(PyTuple_GET_ITEM(all.ptr(), static_cast<Py_ssize_t>(i)), bin, orientations,
                                   [i] { return "items[" + std::to_string(i) + "]"; }, &checked));
  }
  return std::make_shared<FixedItems>(std::move(set));
}

// Marks an object as worked on by a call that runs with the GIL released (Policy.act,
// Model.q_values, VectorPackingEnv.step), for the span of that call. The count is read and changed
// only with the GIL held, so a call holding the GIL sees exactly whether another thread is inside
// the object. A call that would conflict is refused (RuntimeError "used from two threads at once")
// rather than made to wait: these objects are meant for one thread each, and waiting for a lock
// that is held while the GIL is released invites deadlocks. Construct and destroy with the GIL held.
class InUse {
 public:
  explicit InUse(int& count) : count_(count) { ++count_; }
  ~InUse() { --count_; }
  InUse(const InUse&) = delete;
  InUse& operator=(const InUse&) = delete;

 private:
  int& count_;
};

[[noreturn]] void throw_two_threads(const std::string& what, const std::string& other) {
  throw std::logic_error(what + ": used from two threads at once (" + other +
                         " in another thread); use each object from one thread at a time");
}

// A number no other environment of this process has had or will have (an address is reused
// once its environment is freed).
uint64_t new_environment_id() {
  static std::atomic<uint64_t> last{0};
  return ++last;
}

// The C++ side of one environment. Its storage never moves: numpy views of the heightmap, the
// block and the mask point into it and hold a reference to it (not to the Python object).
struct EnvCore {
  EnvCore(const Bin& bin, int orientations) : env(bin, orientations) {}
  bpp::Environment env;
  std::array<int32_t, 3> block{};  // the current block as arrived (0, 0, 0 once the episode is over)
  const uint64_t id = new_environment_id();  // policies know their environment by it
  uint64_t serial = 0;                       // bumped at every reset (policies notice a new episode)
  // Calls reading env with the GIL released (Policy.act, Model.q_values): while there are any,
  // nothing changes it (reset and step refuse), and its mask is already computed (so reading it
  // writes nothing), so several such readers may run at once.
  int readers = 0;

  void refuse_while_read(const char* what) const {
    if (readers) throw_two_threads(what, "Policy.act or Model.q_values is reading this environment");
  }

  void refresh_block() {
    if (env.done()) block = {0, 0, 0};
    else block = {env.current_block().x, env.current_block().y, env.current_block().z};
  }
};

template <typename T>
py::array view(const std::shared_ptr<EnvCore>& core, const T* data, std::vector<py::ssize_t> shape,
               std::vector<py::ssize_t> strides, bool writeable = false) {
  py::capsule owner(new std::shared_ptr<EnvCore>(core),
                    [](void* p) { delete static_cast<std::shared_ptr<EnvCore>*>(p); });
  py::array a(py::dtype::of<T>(), std::move(shape), std::move(strides), data, owner);
  if (!writeable) a.attr("flags").attr("writeable") = false;  // the environment's state: read it, never write it
  return a;
}

}  // namespace

// grevit.PackingEnv (the Gymnasium-style single environment).
class PackingEnv {
 public:
  PackingEnv(const std::array<int, 3>& bin, int orientations, py::handle items, uint64_t seed, bool with_mask,
             const std::string& stability)
      : seed_(seed) {
    const Bin b = bin_of(bin, stability);
    bpp::validate_orientations(orientations);
    core_ = std::make_shared<EnvCore>(b, orientations);
    items_ = make_item_source(items, b, orientations);
    const auto cells = static_cast<py::ssize_t>(b.cells());
    heightmap_ = view(core_, core_->env.state().h.data(), {b.X, b.Y}, {b.Y, 1});
    block_ = view(core_, core_->block.data(), {3}, {sizeof(int32_t)});
    mask_ = view(core_, core_->env.mask().data(), {6 * cells}, {1});
    obs_["heightmap"] = heightmap_;
    obs_["block"] = block_;
    if (with_mask) info_["action_mask"] = mask_;
    // Without the mask in info, a step finds the episode's end by its first feasible action and
    // the mask is computed only when action_mask (or a policy) asks for it.
    core_->env.set_mask_on_demand(!with_mask);
  }

  py::tuple reset(std::optional<uint64_t> seed, std::optional<py::dict> options) {
    core_->refuse_while_read("PackingEnv.reset");
    if (seed) {
      seed_ = *seed;
      episode_ = 0;
    }
    std::vector<Block> seq;
    if (options && options->contains("sequence")) {
      seq = checked_sequence((*options)["sequence"], core_->env.bin(), core_->env.num_orientations(), "options['sequence']");
      core_->refuse_while_read("PackingEnv.reset");  // again: the conversion ran Python code
    } else {
      seq = items_->episode(seed_, episode_++);
    }
    core_->env.reset(std::move(seq));
    ++core_->serial;
    core_->refresh_block();
    update_info();
    return py::make_tuple(obs_, info_);
  }

  // step(action) -> (obs, reward, terminated, truncated, info), as a new tuple reference. Called by
  // fast_step (below) with the Python arguments already read.
  PyObject* step(long long action) {
    bpp::Environment& env = core_->env;
    core_->refuse_while_read("PackingEnv.step");
    if (core_->serial == 0) throw std::logic_error("PackingEnv.step: call reset() first");
    if (env.done()) throw std::logic_error("PackingEnv.step: the episode is over; call reset()");
    if (action < 0 || action >= env.num_actions())
      throw bpp::InputError("PackingEnv.step: action " + std::to_string(action) + " is outside 0.." +
                            std::to_string(env.num_actions() - 1));
    double reward = 0;
    try {
      reward = env.step(static_cast<int>(action));  // checks the action once, changing nothing when it is infeasible
    } catch (const std::invalid_argument&) {
      throw bpp::InputError("PackingEnv.step: action " + std::to_string(action) + " is not feasible for block " +
                            block_text(env.current_block()) + " (see action_mask)");
    }
    core_->refresh_block();
    update_info();
    PyObject* out = PyTuple_New(5);
    if (!out) throw py::error_already_set();
    PyTuple_SET_ITEM(out, 0, obs_.inc_ref().ptr());
    PyTuple_SET_ITEM(out, 1, PyFloat_FromDouble(reward));
    PyTuple_SET_ITEM(out, 2, PyBool_FromLong(env.done() ? 1 : 0));
    PyTuple_SET_ITEM(out, 3, PyBool_FromLong(0));
    PyTuple_SET_ITEM(out, 4, info_.inc_ref().ptr());
    return out;
  }

  // The action that places the current block with extents (dx, dy, dz) at (x, y), or -1 when
  // those extents are no offered orientation of it or the place is outside the bin.
  int placement_action(long long x, long long y, long long dx, long long dy, long long dz) const {
    const bpp::Environment& env = core_->env;
    const Bin& bin = env.bin();
    if (env.done() || x < 0 || y < 0 || x >= bin.X || y >= bin.Y) return -1;
    const Block& b = env.current_block();
    for (int o = 0; o < env.num_orientations(); ++o) {
      const bpp::Dims d = bpp::oriented(b, o);
      if (d.w == dx && d.l == dy && d.h == dz && bpp::orientation_offered(b, o, env.num_orientations()))
        return bpp::encode_action(bin, o, static_cast<int>(x), static_cast<int>(y));
    }
    return -1;
  }

  // Action a as a Python int (a new reference). Those past CPython's small-int cache would be
  // made and freed at every replay step, so this environment keeps one of each.
  PyObject* action_object(int a) {
    if (a <= 256 || a >= core_->env.num_actions()) return PyLong_FromLong(a);  // -1 and small ints: CPython's own
    if (action_ints_.empty()) action_ints_.resize(static_cast<size_t>(core_->env.num_actions()));
    py::object& o = action_ints_[static_cast<size_t>(a)];
    if (!o) o = py::reinterpret_steal<py::object>(PyLong_FromLong(a));
    return o.inc_ref().ptr();
  }

  std::shared_ptr<EnvCore> core() const { return core_; }
  py::array heightmap() const { return heightmap_; }
  py::array action_mask() const {
    (void)core_->env.mask();  // computed now if it is on demand
    return mask_;
  }
  bool with_mask() const { return !core_->env.mask_on_demand(); }
  py::dict observation() const { return obs_; }
  std::array<int, 3> bin() const { return {core_->env.bin().X, core_->env.bin().Y, core_->env.bin().Z}; }
  int orientations() const { return core_->env.num_orientations(); }
  std::string stability() const { return bpp::stability_name(core_->env.bin().stability); }
  int num_actions() const { return core_->env.num_actions(); }
  bool done() const { return core_->env.done(); }
  double ratio() const { return core_->env.ratio(); }
  std::string items() const { return items_->describe(); }
  py::list sequence() const { return to_py(core_->env.sequence()); }
  // (x, y, z, dx, dy, dz, orientation, action) per placed block.
  std::vector<std::array<int, 8>> placements() const {
    std::vector<std::array<int, 8>> out;
    for (const auto& p : core_->env.placements()) out.push_back({p.x, p.y, p.z, p.dx, p.dy, p.dz, p.orientation, p.action});
    return out;
  }

 private:
  void update_info() {
    // Interned keys and direct dict writes: this runs at every step. The keys live as long as the
    // process (a static py::str would be released after the interpreter is gone).
    static PyObject* const ratio_key = PyUnicode_InternFromString("ratio");
    static PyObject* const step_key = PyUnicode_InternFromString("step");
    const py::object ratio = py::reinterpret_steal<py::object>(PyFloat_FromDouble(core_->env.ratio()));
    const py::object step =
        py::reinterpret_steal<py::object>(PyLong_FromSize_t(static_cast<size_t>(core_->env.step_index())));
    if (!ratio_key || !step_key || !ratio || !step || PyDict_SetItem(info_.ptr(), ratio_key, ratio.ptr()) != 0 ||
        PyDict_SetItem(info_.ptr(), step_key, step.ptr()) != 0)
      throw py::error_already_set();
  }

  std::shared_ptr<EnvCore> core_;
  std::shared_ptr<ItemSource> items_;
  uint64_t seed_ = 0, episode_ = 0;
  py::array heightmap_, block_, mask_;
  py::dict obs_, info_;
  std::vector<py::object> action_ints_;  // action_object's ints, made as first needed
};

namespace {

// The actions of VectorPackingEnv.step: n integers, as an array of an integer dtype or a sequence
// of ints (or of objects with __index__, as numpy's). Floats (NaN too) and bools are refused by
// index, as PackingEnv.step refuses them. A sequence is read from a tuple copy: an element's
// __index__ may change the original.
std::vector<int64_t> integer_actions(py::handle actions, size_t n) {
  const std::string what = "VectorPackingEnv.step";
  const auto wrong_count = [&](const std::string& got) {
    return bpp::InputError(what + ": expected " + std::to_string(n) + " actions, got " + got);
  };
  if (py::isinstance<py::array>(actions)) {
    const auto a = py::reinterpret_borrow<py::array>(actions);
    if (a.ndim() != 1 || static_cast<size_t>(a.shape(0)) != n)
      throw wrong_count("shape " + std::string(py::repr(py::cast(std::vector<py::ssize_t>(a.shape(), a.shape() + a.ndim())))));
    const char kind = a.dtype().kind();
    if (kind == 'i' || kind == 'u') {
      const auto ints = py::array_t<int64_t, py::array::c_style | py::array::forcecast>::ensure(a);
      if (!ints) throw py::error_already_set();
      return {ints.data(), ints.data() + n};
    }
    if (kind != 'O')
      throw py::type_error(what + ": actions[0] must be an integer, not " + std::string(py::str(a.dtype())) +
                           " (an array of dtype " + std::string(py::str(a.dtype())) + ")");
  } else if (py::isinstance<py::str>(actions) || py::isinstance<py::bytes>(actions) ||
             !PySequence_Check(actions.ptr())) {
    throw py::type_error(what + ": expected an array or a sequence of " + std::to_string(n) + " integer actions, got " +
                         Py_TYPE(actions.ptr())->tp_name);
  }
  const auto items = py::reinterpret_steal<py::tuple>(PySequence_Tuple(actions.ptr()));
  if (!items) throw py::error_already_set();
  if (items.size() != n) throw wrong_count(std::to_string(items.size()));
  std::vector<int64_t> out(n);
  for (size_t i = 0; i < n; ++i) {
    PyObject* o = PyTuple_GET_ITEM(items.ptr(), static_cast<Py_ssize_t>(i));
    const std::string name = "actions[" + std::to_string(i) + "]";
    if (!PyIndex_Check(o) || PyBool_Check(o))
      throw py::type_error(what + ": " + name + " must be an integer, not " + Py_TYPE(o)->tp_name);
    const auto index = py::reinterpret_steal<py::object>(PyNumber_Index(o));
    if (!index) throw py::error_already_set();
    int overflow = 0;
    out[i] = PyLong_AsLongLongAndOverflow(index.ptr(), &overflow);
    if (overflow) throw bpp::InputError(what + ": " + name + " is out of range");
  }
  return out;
}

}  // namespace

// grevit.VectorPackingEnv: n environments stepped together in C++. Observations and masks are
// batched arrays (views onto buffers this object fills); an episode that ends is reset at once
// (its final ratio is in info["final_ratio"], NaN for the others). step fills those buffers with
// the GIL released: while it runs, the object's other calls from other threads are refused, and
// the arrays must not be read from them.
class VectorPackingEnv {
 public:
  VectorPackingEnv(int num_envs, const std::array<int, 3>& bin, int orientations, py::handle items, uint64_t seed,
                   const std::string& stability)
      : seed_(seed) {
    if (num_envs < 1 || num_envs > 65536) throw bpp::InputError("num_envs " + std::to_string(num_envs) + ": expected 1..65536");
    bin_ = bin_of(bin, stability);
    bpp::validate_orientations(orientations);
    orientations_ = orientations;
    items_ = make_item_source(items, bin_, orientations);
    for (int i = 0; i < num_envs; ++i) envs_.emplace_back(bin_, orientations);
    const auto n = static_cast<py::ssize_t>(num_envs);
    const auto cells = static_cast<py::ssize_t>(bin_.cells());
    heightmaps_ = py::array_t<uint8_t>({n, static_cast<py::ssize_t>(bin_.X), static_cast<py::ssize_t>(bin_.Y)});
    blocks_ = py::array_t<int32_t>({n, py::ssize_t{3}});
    masks_ = py::array_t<uint8_t>({n, 6 * cells});
    rewards_ = py::array_t<double>(n);
    terminated_ = py::array_t<bool>(n);
    truncated_ = py::array_t<bool>(n);
    final_ratio_ = py::array_t<double>(n);
    std::fill_n(truncated_.mutable_data(), n, false);
    heightmap_data_ = heightmaps_.mutable_data();
    mask_data_ = masks_.mutable_data();
    block_data_ = blocks_.mutable_data();
    obs_["heightmap"] = heightmaps_;
    obs_["block"] = blocks_;
    info_["action_mask"] = masks_;
    info_["final_ratio"] = final_ratio_;
  }

  // Env i plays episodes (seed_i, 0), (seed_i, 1), ... with seed_i = sequence_seed(seed, i).
  py::tuple reset(std::optional<uint64_t> seed) {
    refuse_while_stepping("VectorPackingEnv.reset");
    if (seed) seed_ = *seed;
    episodes_.assign(envs_.size(), 0);
    for (size_t i = 0; i < envs_.size(); ++i) start_episode(i);
    std::fill_n(final_ratio_.mutable_data(), envs_.size(), std::numeric_limits<double>::quiet_NaN());
    return py::make_tuple(obs_, info_);
  }

  py::tuple step(py::handle actions) {
    const std::vector<int64_t> a = integer_actions(actions, envs_.size());  // may run Python code (__index__)
    refuse_while_stepping("VectorPackingEnv.step");
    if (episodes_.empty()) throw std::logic_error("VectorPackingEnv.step: call reset() first");
    for (size_t i = 0; i < envs_.size(); ++i) {
      const auto& mask = envs_[i].mask();
      if (a[i] < 0 || a[i] >= envs_[i].num_actions() || !mask[static_cast<size_t>(a[i])])
        throw bpp::InputError("VectorPackingEnv.step: action " + std::to_string(a[i]) + " of environment " +
                              std::to_string(i) + " is not feasible (see info['action_mask'])");
    }
    double* rewards = rewards_.mutable_data();
    bool* terminated = terminated_.mutable_data();
    double* final_ratio = final_ratio_.mutable_data();
    {
      const InUse stepping(stepping_);
      py::gil_scoped_release release;
      for (size_t i = 0; i < envs_.size(); ++i) {
        rewards[i] = envs_[i].step(static_cast<int>(a[i]));
        const bool done = envs_[i].done();
        terminated[i] = done;
        final_ratio[i] = done ? envs_[i].ratio() : std::numeric_limits<double>::quiet_NaN();
        if (done) start_episode(i);
        else copy_out(i);
      }
    }
    return py::make_tuple(obs_, rewards_, terminated_, truncated_, info_);
  }

  int num_envs() const { return static_cast<int>(envs_.size()); }
  std::array<int, 3> bin() const { return {bin_.X, bin_.Y, bin_.Z}; }
  int orientations() const { return orientations_; }
  std::string stability() const { return bpp::stability_name(bin_.stability); }
  int num_actions() const { return bin_.num_actions(); }
  std::vector<double> ratios() const {
    refuse_while_stepping("VectorPackingEnv.ratios");
    std::vector<double> r;
    for (const auto& e : envs_) r.push_back(e.ratio());
    return r;
  }

 private:
  void refuse_while_stepping(const char* what) const {
    if (stepping_) throw_two_threads(what, "VectorPackingEnv.step is running");
  }
  void start_episode(size_t i) {
    envs_[i].reset(items_->episode(bpp::sequence_seed(seed_, i), episodes_[i]++));
    copy_out(i);
  }
  // Writes environment i's heightmap, mask and block into the batch buffers (no Python calls:
  // runs without the GIL).
  void copy_out(size_t i) {
    const bpp::Environment& e = envs_[i];
    std::copy_n(e.state().h.data(), bin_.cells(), heightmap_data_ + i * static_cast<size_t>(bin_.cells()));
    std::copy(e.mask().begin(), e.mask().end(), mask_data_ + i * static_cast<size_t>(bin_.num_actions()));
    int32_t* b = block_data_ + 3 * i;
    if (e.done()) b[0] = b[1] = b[2] = 0;
    else {
      b[0] = e.current_block().x;
      b[1] = e.current_block().y;
      b[2] = e.current_block().z;
    }
  }

  Bin bin_;
  int orientations_ = 0;
  std::shared_ptr<ItemSource> items_;
  uint64_t seed_;
  int stepping_ = 0;  // InUse: step is working with the GIL released
  std::vector<bpp::Environment> envs_;
  std::vector<uint64_t> episodes_;
  py::array_t<uint8_t> heightmaps_, masks_;
  py::array_t<int32_t> blocks_;
  py::array_t<double> rewards_, final_ratio_;
  py::array_t<bool> terminated_, truncated_;
  uint8_t* heightmap_data_ = nullptr;
  uint8_t* mask_data_ = nullptr;
  int32_t* block_data_ = nullptr;
  py::dict obs_, info_;
};

using Model = std::shared_ptr<const bpp::agent::GREViTNetwork>;
class Policy;

namespace {

// The Python name of each bound class, for messages.
template <typename T>
constexpr const char* kClassName = nullptr;
template <>
constexpr const char* kClassName<PackingEnv> = "PackingEnv";
template <>
constexpr const char* kClassName<VectorPackingEnv> = "VectorPackingEnv";
template <>
constexpr const char* kClassName<bpp::agent::GREViTNetwork> = "Model";
template <>
constexpr const char* kClassName<Policy> = "Policy";

// The C++ object of `self`, an instance of T's class or of a Python subclass of it (the caller
// has checked that). pybind11 keeps a single-base instance's object in its first value slot; with
// several bound bases (class E(VectorPackingEnv, PackingEnv)) T's own slot is looked up. An
// instance made by __new__ alone has none (pybind11's dispatch would hand a method a block of
// raw memory in its place): a TypeError.
template <typename T>
T& cpp_object(PyObject* self) {
  auto* inst = reinterpret_cast<py::detail::instance*>(self);
  if (inst->simple_layout) {
    if (inst->simple_holder_constructed) return *static_cast<T*>(inst->simple_value_holder[0]);
  } else {
    static const py::detail::type_info* const type = py::detail::get_type_info(typeid(T));
    const py::detail::value_and_holder vh = inst->get_value_and_holder(type, /*throw_if_missing=*/false);
    if (vh.inst && vh.holder_constructed()) return *vh.value_ptr<T>();
  }
  throw py::type_error(std::string(kClassName<T>) + ": the object was not initialised (made by __new__ without " +
                       "__init__, or a subclass __init__ that does not call super().__init__)");
}

// cpp_object of `h`, checked to be an instance of T's class; `what` names it in the message.
template <typename T>
T& checked_object(py::handle h, const std::string& what) {
  static PyTypeObject* const type = py::detail::get_type_info(typeid(T))->type;
  if (!PyObject_TypeCheck(h.ptr(), type))
    throw py::type_error(what + ": expected a " + kClassName<T> + ", got " + Py_TYPE(h.ptr())->tp_name);
  return cpp_object<T>(h.ptr());
}

// A member function M of a bound class as a function of `self`, which it finds with
// checked_object: what every method and property of the module's classes is bound as.
template <auto M>
struct Method;
template <typename T, typename R, typename... A, R (T::*M)(A...)>
struct Method<M> {
  static R call(py::handle self, A... a) { return (checked_object<T>(self, kClassName<T>).*M)(std::forward<A>(a)...); }
};
template <typename T, typename R, typename... A, R (T::*M)(A...) const>
struct Method<M> {
  static R call(py::handle self, A... a) { return (checked_object<T>(self, kClassName<T>).*M)(std::forward<A>(a)...); }
};
template <auto M>
constexpr auto method = &Method<M>::call;

}  // namespace

// A placement policy playing a PackingEnv: told of every placement of the environment's episode
// (whoever chose it) before it decides, and shown the blocks after the current one when it looks
// ahead, exactly as bpp::run_episode does.
class Policy {
 public:
  Policy(std::unique_ptr<bpp::PlacementPolicy> p) : policy_(std::move(p)) {}

  int act(py::handle env) {
    if (deciding_) throw_two_threads("Policy.act", "this policy is deciding");
    const auto core = checked_object<PackingEnv>(env, "Policy.act: env").core();
    const bpp::Environment& e = core->env;
    if (core->serial == 0 || e.done()) throw std::logic_error("Policy.act: the environment's episode is over or not started");
    if (core->id != last_env_ || core->serial != last_serial_) {
      policy_->reset(e.bin(), e.num_orientations());
      last_env_ = core->id;
      last_serial_ = core->serial;
      observed_ = 0;
    }
    const auto& placed = e.placements();
    if (placed.size() == observed_ + 1) {
      policy_->observe(e.state(), placed.back());  // the usual case: the state right after it
    } else if (placed.size() > observed_) {
      bpp::State s(e.bin());  // placements it has not seen: rebuild each state after them
      for (size_t i = 0; i < placed.size(); ++i) {
        bpp::apply_placement(s, {placed[i].dx, placed[i].dy, placed[i].dz}, placed[i].x, placed[i].y);
        if (i >= observed_) policy_->observe(s, placed[i]);
      }
    }
    observed_ = placed.size();
    bpp::show_preview(*policy_, e.sequence(), e.step_index());
    const uint8_t* mask = e.mask().data();  // computed now if on demand: readers of the env then write nothing
    const InUse deciding(deciding_), reading(core->readers);
    py::gil_scoped_release release;
    return policy_->choose(e.state(), e.current_block(), mask);
  }

  std::string name() const { return policy_->name(); }
  int lookahead() const { return policy_->lookahead(); }

 private:
  std::unique_ptr<bpp::PlacementPolicy> policy_;
  int deciding_ = 0;        // InUse: act is choosing with the GIL released
  uint64_t last_env_ = 0;   // the EnvCore::id and serial of the episode it was last told of
  uint64_t last_serial_ = 0;
  size_t observed_ = 0;
};

namespace {

// The network of a Model object (checked to be an initialised one).
std::shared_ptr<bpp::agent::GREViTNetwork> model_of(py::handle h, const std::string& what) {
  (void)checked_object<bpp::agent::GREViTNetwork>(h, what);
  return h.cast<std::shared_ptr<bpp::agent::GREViTNetwork>>();
}

Policy make_policy(const std::string& name, py::object model, const py::kwargs& settings) {
  std::vector<std::pair<std::string, std::string>> options;
  Model critic;
  if (!model.is_none()) {
    if (py::isinstance<py::str>(model)) options.emplace_back("model", model.cast<std::string>());
    else critic = model_of(model, "policy: model");
  }
  for (auto [k, v] : settings) options.emplace_back(k.cast<std::string>(), py::str(v).cast<std::string>());
  const cli::Flags flags = cli::policy_options(options, "policy");
  return Policy(cli::make_policy(name, flags, critic));
}

}  // namespace

namespace {

// The module's C++ -> Python exception mapping, for pybind11's translator and the vectorcall
// methods alike: rethrows `p` and sets the Python error for the kinds it knows (bad input:
// ValueError; a call out of order: RuntimeError); any other exception propagates.
void set_python_error(std::exception_ptr p) {
  try {
    std::rethrow_exception(p);
  } catch (const bpp::InputError& e) {
    PyErr_SetString(PyExc_ValueError, e.what());
  } catch (const cli::UsageError& e) {
    PyErr_SetString(PyExc_ValueError, e.what());
  } catch (const std::logic_error& e) {
    PyErr_SetString(PyExc_RuntimeError, e.what());
  }
}

// The two calls a Python replay loop makes per block, env.step(action) and
// env.placement_action(x, y, dx, dy, dz), as CPython vectorcall methods: pybind11's generic
// dispatch and conversions take ~0.4 us a call, more than the environment's own step. Arguments
// are Python ints (or anything with __index__, as numpy integers), positional or by name; errors
// are the exceptions the rest of the module raises (ValueError for bad input, RuntimeError for a
// call out of order, TypeError for a wrong argument).

// The i-th argument named names[i], positional or keyword; false with TypeError set when it is
// missing, given twice, unknown, or not an integer (ValueError when beyond 64 bits).
template <size_t N>
bool int_arguments(const char* function, PyObject* const* args, Py_ssize_t nargs, PyObject* kwnames,
                   const std::array<const char*, N>& names, std::array<long long, N>& out) {
  std::array<PyObject*, N> given{};
  if (nargs > static_cast<Py_ssize_t>(N)) {
    PyErr_Format(PyExc_TypeError, "%s() takes %zu arguments, %zd given", function, N, nargs);
    return false;
  }
  for (Py_ssize_t i = 0; i < nargs; ++i) given[static_cast<size_t>(i)] = args[i];
  const Py_ssize_t nkw = kwnames ? PyTuple_GET_SIZE(kwnames) : 0;
  for (Py_ssize_t k = 0; k < nkw; ++k) {
    PyObject* key = PyTuple_GET_ITEM(kwnames, k);
    size_t i = 0;
    while (i < N && PyUnicode_CompareWithASCIIString(key, names[i]) != 0) ++i;
    if (i == N) {
      PyErr_Format(PyExc_TypeError, "%s() got an unexpected keyword argument '%U'", function, key);
      return false;
    }
    if (given[i]) {
      PyErr_Format(PyExc_TypeError, "%s() got multiple values for argument '%s'", function, names[i]);
      return false;
    }
    given[i] = args[nargs + k];
  }
  for (size_t i = 0; i < N; ++i) {
    if (!given[i]) {
      PyErr_Format(PyExc_TypeError, "%s() missing argument '%s'", function, names[i]);
      return false;
    }
    int overflow = 0;
    if (PyLong_CheckExact(given[i])) {
      out[i] = PyLong_AsLongLongAndOverflow(given[i], &overflow);
    } else {
      if (!PyIndex_Check(given[i]) || PyBool_Check(given[i])) {
        PyErr_Format(PyExc_TypeError, "%s(): '%s' must be an integer, not %s", function, names[i],
                     Py_TYPE(given[i])->tp_name);
        return false;
      }
      const py::object index = py::reinterpret_steal<py::object>(PyNumber_Index(given[i]));
      if (!index) return false;
      out[i] = PyLong_AsLongLongAndOverflow(index.ptr(), &overflow);
    }
    if (overflow) {
      PyErr_Format(PyExc_ValueError, "%s(): '%s' is out of range", function, names[i]);
      return false;
    }
  }
  return true;
}

// Runs `body` (returning a new reference), turning C++ exceptions into the module's Python ones
// (set_python_error; any other exception is a RuntimeError, as pybind11 makes it).
template <typename Body>
PyObject* guarded(Body&& body) {
  try {
    return body();
  } catch (py::error_already_set& e) {
    e.restore();
  } catch (const py::builtin_exception& e) {
    e.set_error();
  } catch (...) {
    try {
      set_python_error(std::current_exception());
    } catch (const std::exception& e) {
      PyErr_SetString(PyExc_RuntimeError, e.what());
    } catch (...) {
      PyErr_SetString(PyExc_RuntimeError, "unknown C++ exception");
    }
  }
  return nullptr;
}

// The PackingEnv of `self`, which the method descriptor has checked to be an instance of the
// bound class or of a Python subclass (a generic cast would look its type up on every call).
PackingEnv& env_of(PyObject* self) { return cpp_object<PackingEnv>(self); }

constexpr std::array<const char*, 1> kStepArguments{"action"};
constexpr std::array<const char*, 5> kPlacementArguments{"x", "y", "dx", "dy", "dz"};

PyObject* fast_step(PyObject* self, PyObject* const* args, Py_ssize_t nargs, PyObject* kwnames) {
  return guarded([&]() -> PyObject* {
    std::array<long long, 1> a;
    if (!int_arguments("step", args, nargs, kwnames, kStepArguments, a)) return nullptr;
    return env_of(self).step(a[0]);
  });
}

PyObject* fast_placement_action(PyObject* self, PyObject* const* args, Py_ssize_t nargs, PyObject* kwnames) {
  return guarded([&]() -> PyObject* {
    std::array<long long, 5> a;
    if (!int_arguments("placement_action", args, nargs, kwnames, kPlacementArguments, a)) return nullptr;
    return env_of(self).action_object(env_of(self).placement_action(a[0], a[1], a[2], a[3], a[4]));
  });
}

// Adds `function` to `cls` as the method `def.ml_name` (a method descriptor, as a C type's own).
void add_fast_method(py::handle cls, PyMethodDef& def) {
  const py::object descriptor =
      py::reinterpret_steal<py::object>(PyDescr_NewMethod(reinterpret_cast<PyTypeObject*>(cls.ptr()), &def));
  if (!descriptor || PyObject_SetAttrString(cls.ptr(), def.ml_name, descriptor.ptr()) != 0) throw py::error_already_set();
}

PyMethodDef step_method{"step", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)()>(fast_step)),
                        METH_FASTCALL | METH_KEYWORDS,
                        "step(action) -> (obs, reward, terminated, truncated, info): places the current block by "
                        "action (an index below num_actions; ValueError when it is not feasible)"};
PyMethodDef placement_action_method{
    "placement_action", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)()>(fast_placement_action)),
    METH_FASTCALL | METH_KEYWORDS,
    "placement_action(x, y, dx, dy, dz) -> the action placing the current block with extents (dx, dy, dz) at "
    "(x, y), or -1 when those extents are no offered orientation of it or (x, y) is outside the bin"};

}  // namespace

}  // namespace grevit::python

PYBIND11_MODULE(_grevit, m) {
  using namespace grevit;
  using namespace grevit::python;
  m.doc() = "grevit: online 3D bin packing (the C++ environment, heuristics and GREViT planners)";
  // The version of the C++ project (project(grevit VERSION ...)), passed in by python/CMakeLists.txt.
  m.attr("__version__") = GREVIT_PYTHON_VERSION;
  py::register_exception_translator([](std::exception_ptr p) {
    if (p) set_python_error(p);
  });

  py::class_<PackingEnv> packing_env(m, "PackingEnv", "One bin, one episode at a time, with the Gymnasium API (see grevit.PackingEnv)");
  packing_env
      .def(py::init<const std::array<int, 3>&, int, py::handle, uint64_t, bool, const std::string&>(),
           py::arg("bin") = std::array<int, 3>{10, 10, 10}, py::arg("orientations") = 6, py::arg("items") = "random",
           py::arg("seed") = 0, py::arg("action_mask") = true, py::arg("stability") = "zhao",
           "bin: (X, Y, Z) in cells; orientations: 1, 2 or 6 allowed rotations of a block; items: a generator name "
           "(random, cut1, cut2), an items file (*.json), a list of blocks or a list of sequences; seed: the "
           "generator's seed; action_mask: whether info carries the mask; stability: zhao, pct or none. ValueError "
           "naming the argument for any that is out of range")
      .def("reset", method<&PackingEnv::reset>, py::arg("seed") = py::none(), py::arg("options") = py::none(),
           "starts the next episode and returns (obs, info): with seed, the first episode of that seed; with "
           "options={'sequence': [...]}, those blocks")
      .def_property_readonly("heightmap", method<&PackingEnv::heightmap>,
                             "the bin's heightmap, a read-only uint8 (X, Y) view that every step updates")
      .def_property_readonly("action_mask", method<&PackingEnv::action_mask>,
                             "the 0/1 feasibility of every action for the current block, a read-only uint8 "
                             "(6*X*Y,) view (computed now when the environment was made with action_mask=False)")
      .def_property_readonly("mask_in_info", method<&PackingEnv::with_mask>,
                             "whether info['action_mask'] is given (the constructor's action_mask)")
      .def_property_readonly("observation", method<&PackingEnv::observation>,
                             "the current observation, {'heightmap': (X, Y) uint8, 'block': (3,) int32}, as step "
                             "returns it")
      .def_property_readonly("bin", method<&PackingEnv::bin>, "the bin's size (X, Y, Z) in cells")
      .def_property_readonly("orientations", method<&PackingEnv::orientations>,
                             "how many orientations of a block are allowed (1, 2 or 6)")
      .def_property_readonly("stability", method<&PackingEnv::stability>, "the stability rule: zhao, pct or none")
      .def_property_readonly("num_actions", method<&PackingEnv::num_actions>,
                             "the size of the action space, 6*X*Y (action o*X*Y + x*Y + y)")
      .def_property_readonly("done", method<&PackingEnv::done>,
                             "whether the episode is over (its sequence is exhausted or the next block fits nowhere)")
      .def_property_readonly("ratio", method<&PackingEnv::ratio>,
                             "the packing ratio so far: the placed blocks' volume over the bin's")
      .def_property_readonly("items", method<&PackingEnv::items>,
                             "where the episodes come from, in words (a generator's name or how many sequences "
                             "were given)")
      .def_property_readonly("sequence", method<&PackingEnv::sequence>, "the episode's blocks, a list of (a, b, c) tuples")
      .def_property_readonly("placements", method<&PackingEnv::placements>,
                             "the episode's placements so far, one (x, y, z, dx, dy, dz, orientation, action) per "
                             "block");
  add_fast_method(packing_env, step_method);
  add_fast_method(packing_env, placement_action_method);
  // CPython specialises a call of a method descriptor only for instances of exactly the
  // descriptor's class, so grevit.PackingEnv (the Python subclass) gets its own descriptors too.
  m.def("_add_fast_methods", [packing_env](py::handle cls) {
    if (!PyType_Check(cls.ptr()) || !PyType_IsSubtype(reinterpret_cast<PyTypeObject*>(cls.ptr()),
                                                      reinterpret_cast<PyTypeObject*>(packing_env.ptr())))
      throw bpp::InputError("_add_fast_methods: expected a subclass of PackingEnv");
    add_fast_method(cls, step_method);
    add_fast_method(cls, placement_action_method);
  }, py::arg("cls"), "gives a Python subclass of PackingEnv its own step and placement_action descriptors");

  py::class_<VectorPackingEnv>(m, "VectorPackingEnv",
                               "n environments stepped together in C++ (see grevit.VectorPackingEnv)")
      .def(py::init<int, const std::array<int, 3>&, int, py::handle, uint64_t, const std::string&>(), py::arg("num_envs"),
           py::arg("bin") = std::array<int, 3>{10, 10, 10}, py::arg("orientations") = 6, py::arg("items") = "random",
           py::arg("seed") = 0, py::arg("stability") = "zhao",
           "num_envs: 1..65536 environments; the other arguments as PackingEnv's (environment i plays the episodes "
           "of seed sequence_seed(seed, i))")
      .def("reset", method<&VectorPackingEnv::reset>, py::arg("seed") = py::none(),
           "starts every environment's first episode (of seed, when given) and returns the batched (obs, info)")
      .def("step", method<&VectorPackingEnv::step>, py::arg("actions"),
           "places every environment's current block and returns the batched (obs, rewards, terminated, truncated, "
           "info); actions: one integer action per environment (an integer array or a sequence of ints). An "
           "environment whose episode ends is reset at once (info['final_ratio'] holds its ratio)")
      .def_property_readonly("num_envs", method<&VectorPackingEnv::num_envs>, "how many environments step together")
      .def_property_readonly("bin", method<&VectorPackingEnv::bin>, "the bin's size (X, Y, Z) in cells")
      .def_property_readonly("orientations", method<&VectorPackingEnv::orientations>,
                             "how many orientations of a block are allowed (1, 2 or 6)")
      .def_property_readonly("stability", method<&VectorPackingEnv::stability>, "the stability rule: zhao, pct or none")
      .def_property_readonly("num_actions", method<&VectorPackingEnv::num_actions>,
                             "the size of one environment's action space, 6*X*Y")
      .def_property_readonly("ratios", method<&VectorPackingEnv::ratios>,
                             "each environment's packing ratio so far in its current episode");

  py::class_<bpp::agent::GREViTNetwork, std::shared_ptr<bpp::agent::GREViTNetwork>>(
      m, "Model", "a GREViT critic, loaded by load_model(path); played by greedy, mcts_planner and rollout_planner")
      .def_property_readonly("max_side", [](py::handle self) {
        return checked_object<bpp::agent::GREViTNetwork>(self, "Model").config().max_side;
      }, "the largest bin side its positional tables cover (the training bin's)")
      .def("q_values", [](py::handle self, py::handle env) {
        const auto core = checked_object<PackingEnv>(env, "Model.q_values: env").core();
        const auto& e = core->env;
        bpp::agent::GREViTPolicy greedy(model_of(self, "Model"), e.num_orientations());
        if (core->serial == 0 || e.done()) throw std::logic_error("Model.q_values: the episode is over or not started");
        const uint8_t* mask = e.mask().data();  // computed now if on demand (see Policy.act)
        std::vector<float> q;
        {
          const InUse reading(core->readers);
          py::gil_scoped_release release;
          q = greedy.q_values(e.state(), e.current_block(), mask);
        }
        return py::array_t<float>(static_cast<py::ssize_t>(q.size()), q.data());
      }, py::arg("env"), "Q of every action of the environment's current block (-inf where not evaluated: infeasible, or, for a model with flush placements, not flush)");
  m.def("load_model", [](const std::string& path) {
    try {
      return std::shared_ptr<bpp::agent::GREViTNetwork>(bpp::agent::load_model(path));
    } catch (const std::runtime_error& e) {
      throw bpp::InputError(e.what());
    }
  }, py::arg("path"), "loads a model written by grevit train (e.g. models/grevit-bin10.safetensors)");

  py::class_<Policy>(m, "Policy", "a placement policy: act(env) -> action index, or -1 when it closes the bin")
      .def("act", method<&Policy::act>, py::arg("env"), "env: a PackingEnv; the action it chooses for its current block")
      .def_property_readonly("name", method<&Policy::name>, "the policy's name, as grevit eval prints it")
      .def_property_readonly("lookahead", method<&Policy::lookahead>,
                             "how many blocks it looks at, the current one included (1: no preview)");
  m.def("policy", &make_policy, py::arg("name"), py::arg("model") = py::none(),
        "a policy by its grevit eval name; settings as keyword arguments named as eval's flags (top_actions=8)");
  m.def("heuristic_names", [] { return bpp::heuristic_names(); },
        "the heuristics' names, as grevit eval --policy takes them");
  m.def("policy_names", [] { return cli::policy_names(); },
        "every policy name policy() takes: the heuristics and the learned ones (grevit, grevit-plan)");

  m.def("generate_sequence", [](const std::string& dataset, const std::array<int, 3>& bin, uint64_t seed) {
    return to_py(bpp::generate_sequence(bpp::parse_dataset(dataset), bin_of(bin), seed));
  }, py::arg("dataset"), py::arg("bin"), py::arg("seed"),
     "one sequence of the generator `dataset` (random, cut1, cut2) for bin (X, Y, Z) from seed: a list of (a, b, c) "
     "tuples");
  m.def("generate_sequences", [](const std::string& dataset, const std::array<int, 3>& bin, int count, uint64_t seed) {
    return to_py(bpp::generate_sequences(bpp::parse_dataset(dataset), bin_of(bin), count, seed));
  }, py::arg("dataset"), py::arg("bin"), py::arg("count"), py::arg("seed"), "as grevit gen: sequence i from sequence_seed(seed, i); a list of lists of (a, b, c) tuples");
  m.def("sequence_seed", &bpp::sequence_seed, py::arg("seed"), py::arg("index"),
        "the seed of sequence `index` of a set generated from `seed` (as grevit gen derives it)");
  // Millimetres at the edges (examples/grevit/millimetres.h: the same grid and messages as
  // grevit serve's "resolution_mm" and the CLI's --resolution-mm).
  m.def("millimetre_bin", [](const std::array<double, 3>& bin_mm, double resolution_mm) {
    cli::check_resolution_mm(resolution_mm, "resolution_mm");
    const Bin b = cli::bin_cells(bin_mm, resolution_mm, "bin_mm");
    return std::make_tuple(b.X, b.Y, b.Z);
  }, py::arg("bin_mm"), py::arg("resolution_mm"),
     "the cells (X, Y, Z) of a bin measured in millimetres on a grid of resolution_mm per cell: floor(side / "
     "resolution_mm), so the grid lies inside the real bin; ValueError naming the side and the limit "
     "(100 cells per floor side, 255 high) otherwise");
  m.def("millimetre_box", [](const std::array<double, 3>& box_mm, double resolution_mm,
                             std::optional<std::array<int, 3>> bin, int orientations, const std::string& field) {
    cli::check_resolution_mm(resolution_mm, "resolution_mm");
    const auto c = cli::box_cells(box_mm, resolution_mm, field);
    if (bin) {
      const Bin b = bin_of(*bin);
      bpp::validate_orientations(orientations);
      const Block block{c[0], c[1], c[2]};
      bool fits = false;
      for (int o = 0; o < orientations && !fits; ++o) {
        const bpp::Dims d = bpp::oriented(block, o);
        fits = d.w <= b.X && d.l <= b.Y && d.h <= b.Z;
      }
      if (!fits)
        throw bpp::InputError("'" + field + "' " + cli::mm_text(box_mm) + " (" + block_text(block) + " cells, rounded up) "
                              "fits the empty " + bpp::to_string(b) + " cell bin in none of its " +
                              std::to_string(orientations) + " orientations");
    }
    return std::make_tuple(c[0], c[1], c[2]);
  }, py::arg("box_mm"), py::arg("resolution_mm"), py::arg("bin") = py::none(), py::arg("orientations") = 6,
     py::arg("field") = "box_mm",
     "the cells (a, b, c) of a box measured in millimetres: ceil(side / resolution_mm), never rounded down, so a "
     "placement in cells stays one in millimetres; with bin (in cells), ValueError unless it fits that bin in one "
     "of its first `orientations` orientations; `field` names the box in messages");
  m.def("read_sequences", [](const std::string& path, std::optional<std::array<int, 3>> bin) {
    std::optional<Bin> b;
    if (bin) b = bin_of(*bin);
    return to_py(bpp::read_sequences_file(path, b));
  }, py::arg("path"), py::arg("bin") = py::none(),
     "reads a sequence file (CSV sequence,x,y,z[,density]) as a list of lists of (a, b, c) tuples "
     "((a, b, c, density) for a block whose density is not 1)");
  m.def("write_sequences", [](const std::string& path, const std::vector<std::vector<std::vector<double>>>& set) {
    bpp::SequenceSet s;
    for (size_t i = 0; i < set.size(); ++i) {
      s.emplace_back();
      for (size_t k = 0; k < set[i].size(); ++k) {
        const auto& b = set[i][k];
        const std::string where = "write_sequences: sequences[" + std::to_string(i) + "][" + std::to_string(k) + "]";
        if (b.size() != 3 && b.size() != 4) throw bpp::InputError(where + ": expected (a, b, c) or (a, b, c, density)");
        int sides[3];
        for (int j = 0; j < 3; ++j) {
          if (!(b[static_cast<size_t>(j)] >= 1 && b[static_cast<size_t>(j)] <= bpp::kMaxBlockSide) ||
              b[static_cast<size_t>(j)] != std::floor(b[static_cast<size_t>(j)]))
            throw bpp::InputError(where + ": side " + std::to_string(j) + " must be an integer in 1.." +
                                  std::to_string(bpp::kMaxBlockSide));
          sides[j] = static_cast<int>(b[static_cast<size_t>(j)]);
        }
        s.back().push_back({sides[0], sides[1], sides[2], b.size() == 4 ? b[3] : 1.0});
      }
    }
    bpp::write_sequences_file(path, s);
  }, py::arg("path"), py::arg("sequences"),
     "writes sequences (a list of lists of (a, b, c) or (a, b, c, density)) as a sequence file that "
     "read_sequences and grevit eval --sequences read");
}

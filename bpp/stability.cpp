#include "bpp/stability.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <queue>
#include <stdexcept>

#include "bpp/error.h"

namespace grevit::bpp {

Stability parse_stability(const std::string& name) {
  if (name == "zhao") return Stability::Zhao;
  if (name == "pct") return Stability::Pct;
  if (name == "none") return Stability::None;
  std::string shown = name.size() > 40 ? name.substr(0, 40) + "..." : name;
  throw InputError("stability rule '" + shown + "': expected zhao (support fractions, the default), pct (PCT's stacking tree) or none");
}

std::string stability_name(Stability rule) {
  switch (rule) {
    case Stability::Zhao: return "zhao";
    case Stability::Pct: return "pct";
    case Stability::None: return "none";
  }
  return "zhao";
}

namespace stability_detail {

using Point = StackingTree::Point;
using Contact = StackingTree::Contact;

std::vector<Point> shrunk_hull(const std::vector<Contact>& contacts) {
  // Andrew's monotone chain over the integer corners, collinear points dropped, so the hull's
  // vertices are exactly its corners.
  std::vector<std::pair<long, long>> p;
  p.reserve(contacts.size() * 4);
  for (const Contact& c : contacts) {
    p.push_back({c.x1, c.y1});
    p.push_back({c.x1, c.y2});
    p.push_back({c.x2, c.y1});
    p.push_back({c.x2, c.y2});
  }
  std::sort(p.begin(), p.end());
  p.erase(std::unique(p.begin(), p.end()), p.end());
  const auto cross = [](const std::pair<long, long>& o, const std::pair<long, long>& a, const std::pair<long, long>& b) {
    return (a.first - o.first) * (b.second - o.second) - (a.second - o.second) * (b.first - o.first);
  };
  std::vector<std::pair<long, long>> h(2 * p.size());
  size_t k = 0;
  for (size_t i = 0; i < p.size(); ++i) {
    while (k >= 2 && cross(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  for (size_t i = p.size() - 1, t = k + 1; i-- > 0;) {
    while (k >= t && cross(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  h.resize(k - 1);  // the last point repeats the first
  double mx = 0, my = 0;
  for (const auto& v : h) {
    mx += static_cast<double>(v.first);
    my += static_cast<double>(v.second);
  }
  mx /= static_cast<double>(h.size());
  my /= static_cast<double>(h.size());
  std::vector<Point> out;
  out.reserve(h.size());
  for (const auto& v : h) {
    const double x = static_cast<double>(v.first), y = static_cast<double>(v.second);
    out.push_back({x - (x - mx) * 0.1, y - (y - my) * 0.1});
  }
  return out;
}

// Centres of mass are sums of products: a centre that is exactly on an edge or on a contact's
// border comes out a rounding error to either side. Within kMargin of it counts as on it (outside,
// as PCT's point_in_polygen counts an edge), so that no decision turns on the order of a sum.
constexpr double kMargin = 1e-9;

bool strictly_inside(const Point* hull, int n, double px, double py) {
  if (!std::isfinite(px) || !std::isfinite(py)) return false;
  for (int i = 0; i < n; ++i) {
    const Point& a = hull[i];
    const Point& b = hull[(i + 1) % n];
    if ((b.x - a.x) * (py - a.y) - (b.y - a.y) * (px - a.x) <= kMargin) return false;
  }
  return n >= 3;
}

void load_shares(const Contact* c, int n, double cx, double cy, double* shares, bool* at_contact_centre) {
  *at_contact_centre = false;
  std::fill(shares, shares + n, 0.0);
  if (n == 1) {
    shares[0] = 1;
    return;
  }
  for (int i = 0; i < n; ++i) {
    if (cx > c[i].x1 + kMargin && cx < c[i].x2 - kMargin && cy > c[i].y1 + kMargin && cy < c[i].y2 - kMargin) {
      shares[i] = 1;  // the centre stands on this contact: it takes the whole load
      return;
    }
  }
  *at_contact_centre = true;
  std::vector<double> ux(static_cast<size_t>(n)), uy(static_cast<size_t>(n));
  for (int i = 0; i < n; ++i) {
    ux[static_cast<size_t>(i)] = (c[i].x1 + c[i].x2) / 2.0;
    uy[static_cast<size_t>(i)] = (c[i].y1 + c[i].y2) / 2.0;
  }
  if (n == 2) {
    // The lever rule between the two contact centres (projections onto the line through them).
    const double bx = ux[0] - ux[1], by = uy[0] - uy[1];
    const double len2 = bx * bx + by * by;
    shares[0] = std::abs((cx - ux[1]) * bx + (cy - uy[1]) * by) / len2;
    shares[1] = std::abs((cx - ux[0]) * bx + (cy - uy[0]) * by) / len2;
    return;
  }
  // Three or more: one equation share_i = r * share_j per pair with PCT's r (its signs included:
  // r = |(c - u_j).b| / ((c - u_i).b), b = u_i - u_j; a pair with (c - u_i).b == 0, within kMargin,
  // gives a zero row),
  // and the shares summing to one; the minimum-norm least-squares solution with numpy's default
  // cut-off for small singular values (eps * max(rows, n)).
  const int rows = n * (n - 1) / 2 + 1;
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(rows, n);
  Eigen::VectorXd v = Eigen::VectorXd::Zero(rows);
  int r = 0;
  for (int i = 0; i + 1 < n; ++i) {
    for (int j = i + 1; j < n; ++j, ++r) {
      const double bx = ux[static_cast<size_t>(i)] - ux[static_cast<size_t>(j)];
      const double by = uy[static_cast<size_t>(i)] - uy[static_cast<size_t>(j)];
      const double num = (cx - ux[static_cast<size_t>(i)]) * bx + (cy - uy[static_cast<size_t>(i)]) * by;
      if (std::abs(num) > kMargin) {
        A(r, i) = 1;
        A(r, j) = -std::abs((cx - ux[static_cast<size_t>(j)]) * bx + (cy - uy[static_cast<size_t>(j)]) * by) / num;
      }
    }
  }
  A.row(rows - 1).setOnes();
  v(rows - 1) = 1;
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeThinU | Eigen::ComputeThinV);
  svd.setThreshold(Eigen::NumTraits<double>::epsilon() * std::max(rows, n));
  const Eigen::VectorXd s = svd.solve(v);
  for (int i = 0; i < n; ++i) shares[i] = s(i);
}

}  // namespace stability_detail

using stability_detail::load_shares;
using stability_detail::shrunk_hull;
using stability_detail::strictly_inside;

double StackingTree::stack_centre_x(int i) const {
  const Box& b = boxes_[static_cast<size_t>(i)];
  return b.moment_x / b.stack_mass;
}
double StackingTree::stack_centre_y(int i) const {
  const Box& b = boxes_[static_cast<size_t>(i)];
  return b.moment_y / b.stack_mass;
}

void StackingTree::clear() {
  boxes_.clear();
  contacts_.clear();
  hull_.clear();
  std::fill(top_.begin(), top_.end(), uint16_t{0});
}

void StackingTree::find_contacts(const uint8_t* heights, int Y, int w, int l, int z, int x, int y,
                                 std::vector<Contact>& out) const {
  out.clear();
  std::vector<int> ids;
  for (int i = x; i < x + w; ++i)
    for (int j = y; j < y + l; ++j)
      if (heights[i * Y + j] == z) {
        const int top = top_[static_cast<size_t>(i * Y + j)];
        if (top == 0) throw_without_tree();  // a raised cell with no box on it
        ids.push_back(top - 1);
      }
  std::sort(ids.begin(), ids.end());
  ids.erase(std::unique(ids.begin(), ids.end()), ids.end());
  for (int id : ids) {
    const Box& s = boxes_[static_cast<size_t>(id)];
    Contact c;
    c.support = id;
    c.x1 = std::max(x, s.x);
    c.y1 = std::max(y, s.y);
    c.x2 = std::min(x + w, s.x + s.w);
    c.y2 = std::min(y + l, s.y + s.l);
    out.push_back(c);
  }
}

namespace {

using ChainLink = StackingTree::ChainLink;

// The loads `link`'s box hands down through its contacts when it carries mass m centred at (cx, cy).
void hand_down(ChainLink& link, double m, double cx, double cy) {
  const size_t n = static_cast<size_t>(link.n);
  std::vector<double> share(n);
  bool at_centres = false;
  load_shares(link.contacts, link.n, cx, cy, share.data(), &at_centres);
  link.mass.resize(n);
  link.load_x.resize(n);
  link.load_y.resize(n);
  for (size_t i = 0; i < n; ++i) {
    const StackingTree::Contact& c = link.contacts[i];
    link.mass[i] = m * share[i];
    link.load_x[i] = at_centres ? (c.x1 + c.x2) / 2.0 : cx;
    link.load_y[i] = at_centres ? (c.y1 + c.y2) / 2.0 : cy;
  }
}

}  // namespace

bool StackingTree::stable(const uint8_t* heights, int Y, int w, int l, int h, int z, int x, int y,
                          double density) const {
  if (z == 0) return true;
  if (top_.empty()) throw_without_tree();
  std::vector<Contact> contacts;
  find_contacts(heights, Y, w, l, z, x, y, contacts);
  const std::vector<Point> hull = shrunk_hull(contacts);
  const double cx = x + w / 2.0, cy = y + l / 2.0;
  if (!strictly_inside(hull.data(), static_cast<int>(hull.size()), cx, cy)) return false;
  std::vector<ChainLink> chain;
  chain.reserve(16);
  chain.push_back({-1, contacts.data(), static_cast<int>(contacts.size()), {}, {}, {}});
  hand_down(chain.back(), static_cast<double>(w) * l * h * density, cx, cy);
  return supports_hold(chain);
}

bool StackingTree::supports_hold(std::vector<ChainLink>& chain) const {
  // Each support of the chain's last box, seen with the loads the chain's boxes would hand it now
  // in place of the loads they hand it today.
  const size_t last = chain.size() - 1;
  for (int k = 0; k < chain[last].n; ++k) {
    const int t = chain[last].contacts[k].support;
    const Box& b = boxes_[static_cast<size_t>(t)];
    if (b.z == 0) continue;  // on the floor
    double m = b.stack_mass, mx = b.moment_x, my = b.moment_y;
    for (const ChainLink& link : chain) {
      for (int i = 0; i < link.n; ++i) {
        const Contact& c = link.contacts[i];
        if (c.support != t) continue;
        if (link.box >= 0) {  // a placed box: its load today is replaced
          m -= c.mass;
          mx -= c.mass * c.load_x;
          my -= c.mass * c.load_y;
        }
        m += link.mass[static_cast<size_t>(i)];
        mx += link.mass[static_cast<size_t>(i)] * link.load_x[static_cast<size_t>(i)];
        my += link.mass[static_cast<size_t>(i)] * link.load_y[static_cast<size_t>(i)];
      }
    }
    if (!(m > 0)) return false;
    if (!strictly_inside(hull_.data() + b.hull_begin, b.hull_end - b.hull_begin, mx / m, my / m)) return false;
    chain.push_back({t, contacts_.data() + b.contact_begin, b.contact_end - b.contact_begin, {}, {}, {}});
    hand_down(chain.back(), m, mx / m, my / m);
    const bool held = supports_hold(chain);
    chain.pop_back();
    if (!held) return false;
  }
  return true;
}

void StackingTree::throw_without_tree() {
  // A state whose heightmap was written without placing boxes (read back from a buffer, built
  // cell by cell) cannot be judged by a rule that weighs the boxes.
  throw std::logic_error("pct stability rule: this state has a heightmap but not its placed boxes "
                         "(only states built by placing blocks can be checked under the pct rule)");
}

void StackingTree::place(const uint8_t* heights, int Y, int w, int l, int h, int z, int x, int y, double density) {
  if (top_.empty()) throw_without_tree();
  if (boxes_.size() >= 65535) throw std::length_error("pct stability rule: more than 65,535 boxes in one bin");
  const int index = static_cast<int>(boxes_.size());
  Box box{};
  box.x = x;
  box.y = y;
  box.z = z;
  box.w = w;
  box.l = l;
  box.h = h;
  box.mass = static_cast<double>(w) * l * h * density;
  box.stack_mass = box.mass;
  box.moment_x = box.mass * (x + w / 2.0);
  box.moment_y = box.mass * (y + l / 2.0);
  box.contact_begin = box.contact_end = static_cast<int>(contacts_.size());
  box.hull_begin = box.hull_end = static_cast<int>(hull_.size());
  if (z > 0) {
    std::vector<Contact> contacts;
    find_contacts(heights, Y, w, l, z, x, y, contacts);
    const std::vector<Point> hull = shrunk_hull(contacts);
    contacts_.insert(contacts_.end(), contacts.begin(), contacts.end());
    hull_.insert(hull_.end(), hull.begin(), hull.end());
    box.contact_end = static_cast<int>(contacts_.size());
    box.hull_end = static_cast<int>(hull_.size());
  }
  boxes_.push_back(box);
  for (int i = x; i < x + w; ++i)
    for (int j = y; j < y + l; ++j) top_[static_cast<size_t>(i * Y + j)] = static_cast<uint16_t>(index + 1);
  // Hand the loads down, highest boxes first: a box's load is final once every box above it is.
  std::priority_queue<std::pair<int, int>> queue;  // (z, index)
  std::vector<bool> queued(boxes_.size(), false);
  queue.push({z, index});
  queued[static_cast<size_t>(index)] = true;
  while (!queue.empty()) {
    const int k = queue.top().second;
    queue.pop();
    const Box& b = boxes_[static_cast<size_t>(k)];
    const int n = b.contact_end - b.contact_begin;
    if (n == 0) continue;
    Contact* c = contacts_.data() + b.contact_begin;
    ChainLink link{k, c, n, {}, {}, {}};
    hand_down(link, b.stack_mass, b.moment_x / b.stack_mass, b.moment_y / b.stack_mass);
    for (int i = 0; i < n; ++i) {
      Box& s = boxes_[static_cast<size_t>(c[i].support)];
      s.stack_mass += link.mass[static_cast<size_t>(i)] - c[i].mass;
      s.moment_x += link.mass[static_cast<size_t>(i)] * link.load_x[static_cast<size_t>(i)] - c[i].mass * c[i].load_x;
      s.moment_y += link.mass[static_cast<size_t>(i)] * link.load_y[static_cast<size_t>(i)] - c[i].mass * c[i].load_y;
      c[i].mass = link.mass[static_cast<size_t>(i)];
      c[i].load_x = link.load_x[static_cast<size_t>(i)];
      c[i].load_y = link.load_y[static_cast<size_t>(i)];
      if (!queued[static_cast<size_t>(c[i].support)]) {
        queued[static_cast<size_t>(c[i].support)] = true;
        queue.push({s.z, c[i].support});
      }
    }
  }
}

}  // namespace grevit::bpp

// Readers of the native FMUs' resources/ files (see resources.hpp).
#include "resources.hpp"

#include "resource_lines.hpp"

#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#ifdef _WIN32
#include <filesystem>
#endif

namespace riapc_fmu {
namespace {

using detail::display_name;
using detail::Lines;
using riapc::clip_text;

std::string percent_decode(const std::string& s) {
  if (s == "%") return "";  // the empty string (native_build._enc)
  auto hex = [](char c) -> int {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
  };
  std::string out;
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s[i] == '%' && i + 2 < s.size()) {
      const int hi = hex(s[i + 1]), lo = hex(s[i + 2]);
      if (hi >= 0 && lo >= 0) {
        out.push_back(static_cast<char>(hi * 16 + lo));
        i += 2;
        continue;
      }
    }
    out.push_back(s[i]);
  }
  return out;
}

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::string cur;
  for (char c : s) {
    if (c == sep) {
      out.push_back(cur);
      cur.clear();
    } else {
      cur.push_back(c);
    }
  }
  out.push_back(cur);
  return out;
}

}  // namespace

std::string read_file(const std::string& path) {
#ifdef _WIN32
  // The path is UTF-8 (a percent-decoded URI); a narrow std::ifstream would read it in the ANSI code page.
  std::ifstream f(std::filesystem::u8path(path), std::ios::binary);
#else
  std::ifstream f(path, std::ios::binary);
#endif
  if (!f) throw ResourceError(display_name(path) + ": cannot be opened (missing from the FMU's resources/ folder?)");
  std::ostringstream ss;
  ss << f.rdbuf();
  if (f.bad()) throw ResourceError(display_name(path) + ": read error");
  return ss.str();
}

std::string uri_to_path(const char* uri) {
  if (uri == nullptr || *uri == '\0') throw ResourceError("fmuResourceLocation is empty");
  std::string s(uri);
  if (s.rfind("file:", 0) == 0) {
    s = s.substr(5);
    if (s.rfind("///", 0) == 0) s = s.substr(2);            // file:///path
    else if (s.rfind("//localhost/", 0) == 0) s = s.substr(11);  // file://localhost/path
    else if (s.rfind("//", 0) == 0) throw ResourceError("fmuResourceLocation '" + clip_text(uri) + "': remote hosts are not supported");
    if (s.find("%00") != std::string::npos)
      throw ResourceError("fmuResourceLocation '" + clip_text(uri) + "': %00 (a NUL byte) cannot be in a path");
    s = percent_decode(s);
#ifdef _WIN32
    // file:///C:/dir (RFC 8089; Wine: file:///Z:/tmp/...) -> C:/dir: the slash before a drive letter
    // is the URI's, not the path's.  ("|" for ":" is the old form some hosts still write.)
    const auto alpha = [](char c) { return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z'); };
    if (s.size() >= 3 && s[0] == '/' && alpha(s[1]) && (s[2] == ':' || s[2] == '|') && (s.size() == 3 || s[3] == '/')) {
      s = s.substr(1);
      s[1] = ':';
    }
#endif
  }
#ifdef _WIN32
  while (s.size() > 1 && (s.back() == '/' || s.back() == '\\') && s[s.size() - 2] != ':') s.pop_back();
#else
  while (s.size() > 1 && s.back() == '/') s.pop_back();
#endif
  return s;
}

std::string plain_path(const char* path) {
  if (path == nullptr || *path == '\0') throw ResourceError("resourcePath is NULL or empty (this FMU needs its resources/ folder)");
  std::string s(path);
#ifdef _WIN32
  while (s.size() > 1 && (s.back() == '/' || s.back() == '\\') && s[s.size() - 2] != ':') s.pop_back();
#else
  while (s.size() > 1 && s.back() == '/') s.pop_back();
#endif
  return s;
}

std::string repr(double x) {
  if (std::isnan(x)) return "nan";
  if (std::isinf(x)) return x > 0 ? "inf" : "-inf";
  // Python's float repr: the shortest digits that round-trip, fixed notation for exponents in
  // [-4, 16), else d.ddde+XX.
  char buf[64];
  auto r = std::to_chars(buf, buf + sizeof(buf), x, std::chars_format::scientific);
  std::string sci(buf, r.ptr);  // "-1.2345e+06"
  const auto e = sci.find('e');
  std::string mant = sci.substr(0, e);
  const int exp = std::atoi(sci.c_str() + e + 1);
  std::string sign;
  if (!mant.empty() && mant[0] == '-') {
    sign = "-";
    mant.erase(0, 1);
  }
  std::string digits;
  for (char ch : mant)
    if (ch != '.') digits.push_back(ch);
  if (exp >= -4 && exp < 16) {
    std::string out;
    if (exp < 0) {
      out = "0." + std::string(static_cast<std::size_t>(-exp - 1), '0') + digits;
    } else if (static_cast<int>(digits.size()) <= exp + 1) {
      out = digits + std::string(static_cast<std::size_t>(exp + 1 - static_cast<int>(digits.size())), '0') + ".0";
    } else {
      out = digits.substr(0, static_cast<std::size_t>(exp + 1)) + "." + digits.substr(static_cast<std::size_t>(exp + 1));
    }
    return sign + out;
  }
  std::string m = digits.substr(0, 1);
  if (digits.size() > 1) m += "." + digits.substr(1);
  char ebuf[16];
  std::snprintf(ebuf, sizeof ebuf, "e%c%02d", exp < 0 ? '-' : '+', exp < 0 ? -exp : exp);
  return sign + m + ebuf;
}

// ------------------------------------------------------------------ variables.txt
std::vector<const ScalarVar*> VariableMap::feed_opt(const std::string& feeds) const {
  std::vector<const ScalarVar*> out;
  for (const ScalarVar& v : vars)
    if (v.feeds == feeds) out.push_back(&v);
  return out;
}

std::vector<const ScalarVar*> VariableMap::feed(const std::string& feeds) const {
  auto out = feed_opt(feeds);
  if (out.empty())
    throw ResourceError("variables.txt: no variable feeds '" + feeds + "' (the FMU's binary needs it; rebuild the FMU)");
  return out;
}

std::vector<const ScalarVar*> VariableMap::base(const std::string& base_name) const {
  std::vector<const ScalarVar*> out;
  for (const ScalarVar& v : vars)
    if (v.base == base_name) out.push_back(&v);
  return out;
}

VariableMap read_variables(const std::string& path) {
  Lines r(path);
  VariableMap m;
  r.expect("riapc-fmu-variables");
  // 2: an FMI 2.0 FMU's (riapc.fmi.native_build.VARIABLES_FORMAT), 3: an FMI 3.0 FMU's (docs/native_fmu.md)
  const int format = static_cast<int>(r.integer("format version", 2, 3));
  r.done();
  r.expect("model");
  m.model = r.word("model identifier");
  r.done();
  r.expect("kind");
  m.kind = r.word("kind");
  r.done();
  if (format == 3) {
    r.expect("fmi");
    m.fmi = static_cast<int>(r.integer("FMI version", 3, 3));
    r.done();
  }
  r.expect("guid");
  m.guid = r.word("guid");
  r.done();
  r.expect("joints");
  m.joints = static_cast<int>(r.integer("joint count", 1, 1000));
  r.done();
  if (format == 3) {
    r.expect("time");
    m.time_vr = static_cast<unsigned>(r.integer("value reference of time", 0, 0xFFFFFFFFL));
    r.done();
    r.expect("n_joints");
    m.n_joints_vr = static_cast<unsigned>(r.integer("value reference of n_joints", 0, 0xFFFFFFFFL));
    r.done();
    if (m.n_joints_vr == m.time_vr) r.fail("time and n_joints have the same value reference");
  }
  while (true) {
    if (!r.next()) r.fail("unexpected end of file, expected 'end'");
    if (r.key() == "end") break;
    if (r.key() != "var") r.fail("expected 'var' or 'end', got '" + r.key() + "'");
    r.skip_key();
    if (m.vars.size() >= 1000000) r.fail("more than 1000000 variables");
    ScalarVar v;
    v.vr = static_cast<unsigned>(r.integer("value reference", 0, 1L << 30));
    v.name = r.word("name");
    v.base = v.name.substr(0, v.name.find('['));
    const std::string type = r.word("type");
    if (type == "Real") v.type = Type::Real;
    else if (type == "Integer") v.type = Type::Integer;
    else if (type == "Boolean") v.type = Type::Boolean;
    else if (type == "String") v.type = Type::String;
    else r.fail("type '" + type + "' is not Real, Integer, Boolean or String");
    const std::string causality = r.word("causality");
    if (causality == "input") v.causality = Causality::input;
    else if (causality == "output") v.causality = Causality::output;
    else if (causality == "parameter") v.causality = Causality::parameter;
    else r.fail("causality '" + causality + "' is not input, output or parameter");
    v.variability = r.word("variability");
    v.feeds = r.word("feeds");
    v.element = static_cast<int>(r.integer("element", -1, 100000));
    const std::string start = percent_decode(r.word("start"));
    switch (v.type) {
      case Type::Real: {
        if (!Lines::parse_double(start, v.start_real) || !std::isfinite(v.start_real))
          r.fail(v.name + ": start '" + clip_text(start, 80) + "' is not a finite number");
        break;
      }
      case Type::Integer: {
        long long x = 0;
        const auto res = std::from_chars(start.data(), start.data() + start.size(), x);
        if (res.ec != std::errc() || res.ptr != start.data() + start.size() || x < -2147483648LL || x > 2147483647LL)
          r.fail(v.name + ": start '" + clip_text(start, 80) + "' is not an Integer");
        v.start_int = static_cast<int>(x);
        break;
      }
      case Type::Boolean:
        if (start != "true" && start != "false") r.fail(v.name + ": start '" + clip_text(start, 80) + "' is not true or false");
        v.start_bool = start == "true";
        break;
      case Type::String:
        v.start_string = start;
        break;
    }
    // "-" = no bound, else a finite number
    auto bound = [&](const char* what, bool& has, double& x) {
      if (r.left() > 0 && r.words()[r.words().size() - r.left()] == "-") {
        r.word(what);
        return;
      }
      has = true;
      x = r.number(v.name + ": " + what);
    };
    bound("low", v.has_low, v.low);
    bound("high", v.has_high, v.high);
    if (v.has_low && v.has_high && !(v.low <= v.high)) r.fail(v.name + ": low > high");
    v.low_open = r.integer("low_open", 0, 1) == 1;
    const std::string unit = r.word("unit");
    v.unit = unit == "-" ? "" : percent_decode(unit);
    const std::string choices = r.word("choices");
    if (choices != "-") {
      for (const std::string& c : split(choices, ',')) {
        const auto eq = c.find('=');
        if (eq == std::string::npos) {
          if (!v.items.empty()) r.fail(v.name + ": choice '" + clip_text(c, 80) + "' is not name=value like the others");
          v.choices.push_back(percent_decode(c));
          continue;
        }
        // an enumeration item: name=value (the value is what fmi2SetInteger sends, the name what the core reads)
        if (v.type != Type::Integer) r.fail(v.name + ": only an Integer can be an enumeration");
        if (!v.choices.empty() && v.items.empty()) r.fail(v.name + ": choice '" + clip_text(c, 80) + "' mixes name=value with plain choices");
        const std::string value = c.substr(eq + 1);
        long long x = 0;
        const auto res = std::from_chars(value.data(), value.data() + value.size(), x);
        if (value.empty() || res.ec != std::errc() || res.ptr != value.data() + value.size() || x < -2147483648LL ||
            x > 2147483647LL)
          r.fail(v.name + ": item '" + clip_text(c, 80) + "' has no Integer value");
        v.items.emplace_back(percent_decode(c.substr(0, eq)), static_cast<int>(x));
        v.choices.push_back(std::to_string(x));
      }
    }
    if (format == 3) {
      v.vr3 = static_cast<unsigned>(r.integer("FMI 3.0 value reference", 0, 0xFFFFFFFFL));
      if (v.vr3 == m.time_vr || v.vr3 == m.n_joints_vr)
        r.fail(v.name + ": value reference " + std::to_string(v.vr3) + " is that of time or n_joints");
      auto it = m.by_vr3.find(v.vr3);
      if (it != m.by_vr3.end()) {  // an element of the array before it: same base name, type, causality, next element
        const ScalarVar& first = m.vars[static_cast<std::size_t>(it->second.front())];
        const ScalarVar& last = m.vars[static_cast<std::size_t>(it->second.back())];
        if (first.base != v.base || first.type != v.type || first.causality != v.causality || v.element != last.element + 1 ||
            it->second.back() + 1 != static_cast<int>(m.vars.size()))
          r.fail(v.name + ": value reference " + std::to_string(v.vr3) + " is already " + first.name +
                 "'s (not the next element of the same array)");
      } else if (v.element > 0) {
        r.fail(v.name + ": an array's first element must have element 0");
      }
    }
    r.done();
    if (m.by_vr.count(v.vr)) r.fail("value reference " + std::to_string(v.vr) + " is declared twice");
    v.slot = m.count[static_cast<int>(v.type)]++;
    m.by_vr[v.vr] = static_cast<int>(m.vars.size());
    if (format == 3) m.by_vr3[v.vr3].push_back(static_cast<int>(m.vars.size()));
    m.vars.push_back(std::move(v));
  }
  if (m.vars.empty()) r.fail("no variables");
  return m;
}

}  // namespace riapc_fmu

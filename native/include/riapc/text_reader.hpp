// The one tokenizer of riapc's line-oriented text files: the model (model_io.cpp), the settings
// (settings_io.cpp) and the native FMUs' resources (native/fmu/src/resources.cpp).
//
// A file is read whole, split into lines and each line into words separated by blanks (space, tab,
// CR, VT, FF); empty lines are skipped.  Every error names the file and the line:
// "resources/model.txt, line 7: mass: 'nan' is not a finite number".  Numbers are parsed with
// std::from_chars (locale-independent, correctly rounded: the text Python's repr writes reads back
// to the bit; no hex floats, no leading '+', nothing after the number), integers checked against a
// range, and a declared count is checked against what the rest of the file can hold before anything
// is allocated for it (check_count), so a corrupted header cannot ask for gigabytes.
#pragma once

#include <charconv>
#include <cmath>
#include <cstddef>
#include <cstdio>
#include <string>
#include <system_error>
#include <utility>
#include <vector>

namespace riapc {

/// At most `max` bytes of `text` for a message (host text, a bad token): longer text is cut at a
/// UTF-8 character boundary and marked with its full length ("...[truncated, 100000 bytes]").
inline std::string clip_text(const std::string& text, std::size_t max = 200) {
  if (text.size() <= max) return text;
  std::size_t cut = max;
  while (cut > 0 && (static_cast<unsigned char>(text[cut]) & 0xC0) == 0x80) --cut;  // not inside a character
  return text.substr(0, cut) + "...[truncated, " + std::to_string(text.size()) + " bytes]";
}

/// A number for a message: at most 12 significant digits ("333.333333333", "1e+300"), "nan", "inf".
inline std::string format_number(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.12g", x);
  return buf;
}

/// A range bound for a message as Python's format(x, "g") writes it (6 significant digits: "1e-06", "75").
inline std::string format_g(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", x);
  return buf;
}

/// Line and word reader; throws `Error` (constructible from a std::string) on every failure.
template <class Error>
class TextReader {
 public:
  /// `text`: the whole file; `name`: how messages name it ("resources/model.txt").
  TextReader(std::string text, std::string name) : text_(std::move(text)), name_(std::move(name)) {}

  /// The next non-empty line split into words; false at the end of the text.
  bool next() {
    words_.clear();
    pos_ = 0;
    while (at_ < text_.size()) {
      std::size_t end = text_.find('\n', at_);
      if (end == std::string::npos) end = text_.size();
      ++lineno_;
      std::size_t i = at_;
      while (i < end) {
        while (i < end && blank(text_[i])) ++i;
        const std::size_t start = i;
        while (i < end && !blank(text_[i])) ++i;
        if (i > start) words_.emplace_back(text_, start, i - start);
      }
      at_ = end + 1;
      if (!words_.empty()) return true;
    }
    at_ = text_.size();
    return false;
  }

  /// The next line must start with `key`; its other words follow.
  void expect(const std::string& key) {
    if (!next()) fail("unexpected end of file, expected '" + key + "'");
    if (words_[0] != key) fail("expected '" + key + "', got '" + clip_text(words_[0], 80) + "'");
    pos_ = 1;
  }
  const std::string& key() const { return words_.at(0); }
  void skip_key() { pos_ = 1; }
  /// Words left on the line.
  std::size_t left() const { return words_.size() - pos_; }
  const std::vector<std::string>& words() const { return words_; }

  std::string word(const std::string& what) {
    if (pos_ >= words_.size()) fail("missing " + what);
    return words_[pos_++];
  }

  /// A finite number (allow_inf: +-inf too, never NaN).
  double number(const std::string& what, bool allow_inf = false) {
    const std::string w = word(what);
    double v = 0.0;
    if (!parse_double(w, v) || std::isnan(v) || (!allow_inf && std::isinf(v)))
      fail(what + ": '" + clip_text(w, 80) + "' is not a " + (allow_inf ? "number" : "finite number"));
    return v;
  }

  long long integer(const std::string& what, long long lo, long long hi) {
    const std::string w = word(what);
    long long v = 0;
    const char* b = w.data();
    const char* e = b + w.size();
    const auto r = std::from_chars(b, e, v);
    if (r.ec != std::errc() || r.ptr != e || v < lo || v > hi)
      fail(what + ": '" + clip_text(w, 80) + "' is not an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
    return v;
  }

  /// The line must have no word left.
  void done() {
    if (pos_ != words_.size()) fail("unexpected extra value '" + clip_text(words_[pos_], 80) + "'");
  }

  /// Bytes of the text after the current line.
  std::size_t bytes_left() const { return at_ < text_.size() ? text_.size() - at_ : 0; }

  /// Refuse a declared `count` of records needing at least `min_bytes` each that the rest of the
  /// file cannot hold (before allocating for them).
  void check_count(long long count, std::size_t min_bytes, const std::string& what) const {
    const double need = static_cast<double>(count) * static_cast<double>(min_bytes);
    if (count < 0 || need > static_cast<double>(bytes_left()))
      fail(what + " " + std::to_string(count) + ": the rest of the file (" + std::to_string(bytes_left()) +
           " bytes) cannot hold that many (at least " + std::to_string(min_bytes) + " bytes each); truncated or corrupted file?");
  }

  [[noreturn]] void fail(const std::string& msg) const { throw Error(name_ + ", line " + std::to_string(lineno_) + ": " + msg); }

  long line() const { return lineno_; }
  const std::string& name() const { return name_; }

  /// The whole word as a double (std::from_chars: no locale, no hex, nothing left over).
  static bool parse_double(const std::string& w, double& out) {
    const char* b = w.data();
    const char* e = b + w.size();
    const auto r = std::from_chars(b, e, out, std::chars_format::general);
    return r.ec == std::errc() && r.ptr == e;
  }

 private:
  static bool blank(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f'; }

  std::string text_, name_;
  std::size_t at_ = 0;  // start of the next line
  std::vector<std::string> words_;
  std::size_t pos_ = 0;
  long lineno_ = 0;
};

}  // namespace riapc

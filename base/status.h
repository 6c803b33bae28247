// base/status.h — errors as values, shared by every subsystem.
//
// A Status is either ok or carries a stable code word (for programs and the wire) and a sentence
// (for the person who must act). Result<T> is a value or a Status. Both are cheap to move and are
// never thrown: exceptions from libraries are caught at the subsystem edge and turned into these.
#ifndef SHASTRA_BASE_STATUS_H_
#define SHASTRA_BASE_STATUS_H_

#include <optional>
#include <cstdint>
#include <string>
#include <string_view>
#include <utility>

namespace shastra {

enum class Code {
  kOk = 0,
  kInvalidArgument,  // a flag, option or request field is wrong
  kNotFound,         // a file, service or object does not exist
  kCorrupt,          // input data is malformed or truncated
  kUnsupported,      // well-formed but not something we handle (type, encoding)
  kIoError,          // the operating system refused a read or write
  kTooLarge,         // a size exceeds a configured limit
  kInternal,         // a bug: an invariant did not hold
  kUnavailable,      // a resource named by a peer cannot be used here (a file a server does not serve)
};

// Stable lower-case code word, e.g. "corrupt"; used in messages and on the wire.
const char* CodeName(Code code);

class Status {
 public:
  Status() = default;
  Status(Code code, std::string message) : code_(code), message_(std::move(message)) {}
  static Status Ok() { return Status(); }

  bool ok() const { return code_ == Code::kOk; }
  Code code() const { return code_; }
  const std::string& message() const { return message_; }
  // "corrupt: foo.nrrd: data file is truncated ..." ; "ok" when ok.
  std::string ToString() const;

 private:
  Code code_ = Code::kOk;
  std::string message_;
};

inline Status InvalidArgument(std::string m) { return Status(Code::kInvalidArgument, std::move(m)); }
inline Status NotFound(std::string m) { return Status(Code::kNotFound, std::move(m)); }
inline Status Corrupt(std::string m) { return Status(Code::kCorrupt, std::move(m)); }
inline Status Unsupported(std::string m) { return Status(Code::kUnsupported, std::move(m)); }
inline Status IoError(std::string m) { return Status(Code::kIoError, std::move(m)); }
inline Status TooLarge(std::string m) { return Status(Code::kTooLarge, std::move(m)); }
inline Status Internal(std::string m) { return Status(Code::kInternal, std::move(m)); }
inline Status Unavailable(std::string m) { return Status(Code::kUnavailable, std::move(m)); }

// A value of T or the Status saying why there is none. Access value() only when ok().
template <typename T>
class Result {
 public:
  Result(T value) : value_(std::move(value)) {}          // NOLINT: implicit on purpose
  Result(Status status) : status_(std::move(status)) {}  // NOLINT: must not be ok
  bool ok() const { return value_.has_value(); }
  const Status& status() const { return status_; }
  T& value() & { return *value_; }
  const T& value() const& { return *value_; }
  T&& value() && { return std::move(*value_); }
  T* operator->() { return &*value_; }
  const T* operator->() const { return &*value_; }

 private:
  std::optional<T> value_;
  Status status_;
};

// Quotes user-supplied text for an error message, cut short so that a hostile or huge input
// cannot flood a log: Quote("abc") == "'abc'".
std::string Quote(std::string_view text, size_t max_chars = 60);
// Lower-case hexadecimal of `size` bytes (digests, nonces): two digits a byte.
std::string HexBytes(const uint8_t* data, size_t size);

}  // namespace shastra

#define SHASTRA_RETURN_IF_ERROR(expr)        \
  do {                                       \
    ::shastra::Status status_ = (expr);      \
    if (!status_.ok()) return status_;       \
  } while (0)

#endif  // SHASTRA_BASE_STATUS_H_

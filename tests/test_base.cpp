// base/: the one number parser (issue 28: "0x10" and " 5" parsed as numbers everywhere, 6.5 was
// truncated to 6, a tag id 2^40 wrapped to 0).
#include <gtest/gtest.h>

#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "skyshade/base/parse_number.hpp"
#include "skyshade/base/read_file.hpp"
#include "skyshade/base/write_file.hpp"
#include "skyshade/error.hpp"

namespace {
using skyshade::IoError;
using skyshade::ParseError;
using skyshade::base::json_integer;
using skyshade::base::parse_decimal;
using skyshade::base::parse_integer;
using skyshade::base::parse_unsigned;

TEST(ParseDecimal, TakesEveryDecimalSpelling) {
  EXPECT_EQ(parse_decimal("5", "x"), 5.0);
  EXPECT_EQ(parse_decimal("+5", "x"), 5.0);
  EXPECT_EQ(parse_decimal("-5.25", "x"), -5.25);
  EXPECT_EQ(parse_decimal(".5", "x"), 0.5);
  EXPECT_EQ(parse_decimal("5.", "x"), 5.0);
  EXPECT_EQ(parse_decimal("1e3", "x"), 1000.0);
  EXPECT_EQ(parse_decimal("1E-3", "x"), 1e-3);
  EXPECT_EQ(parse_decimal("2.5e+2", "x"), 250.0);
  EXPECT_EQ(parse_decimal("0", "x"), 0.0);
  EXPECT_EQ(parse_decimal("-0", "x"), 0.0);
  EXPECT_EQ(parse_decimal("1.7976931348623157e308", "x"), 1.7976931348623157e308);
}

TEST(ParseDecimal, RefusesWhatIsNotADecimalNumber) {
  for (const char* bad : {"", " 5", "5 ", "\t5", "0x10", "0X1p3", "inf", "-inf", "nan", "NaN", "infinity", "5,0",
                          "1e", "1e+", "e5", ".", "+", "-", "--5", "+-5", "5..0", "1.2.3", "5abc", "1_000", "٥"}) {
    EXPECT_THROW(parse_decimal(bad, "--x"), ParseError) << "'" << bad << "'";
  }
}

TEST(ParseDecimal, RefusesOverflowAndUnderflow) {
  EXPECT_THROW(parse_decimal("1e309", "--x"), ParseError);
  EXPECT_THROW(parse_decimal("-1e400", "--x"), ParseError);
  EXPECT_THROW(parse_decimal("1e-400", "--x"), ParseError);
}

TEST(ParseDecimal, MessageNamesTheOptionAndTheText) {
  try {
    parse_decimal("0x10", "--tile");
    FAIL();
  } catch (const ParseError& e) {
    EXPECT_NE(std::string(e.what()).find("--tile"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("'0x10'"), std::string::npos) << e.what();
  }
  // Control bytes are escaped and a huge text is cut, so the message stays one readable line.
  try {
    parse_decimal(std::string("5\n") + std::string(10000, '9'), "--x");
    FAIL();
  } catch (const ParseError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("\\x0a"), std::string::npos) << m;
    EXPECT_LT(m.size(), 200u) << m;
  }
}

TEST(ParseInteger, ExactOrRefused) {
  EXPECT_EQ(parse_integer("6", "x"), 6);
  EXPECT_EQ(parse_integer("+6", "x"), 6);
  EXPECT_EQ(parse_integer("-6", "x"), -6);
  EXPECT_EQ(parse_integer("9223372036854775807", "x"), INT64_MAX);
  for (const char* bad : {"6.5", "6.0", "1e3", "0x10", " 6", "6 ", "", "-", "inf", "9223372036854775808"})
    EXPECT_THROW(parse_integer(bad, "--cols"), ParseError) << "'" << bad << "'";
  EXPECT_EQ(parse_integer("64", "x", 1, 64), 64);
  EXPECT_THROW(parse_integer("65", "x", 1, 64), ParseError);
  EXPECT_THROW(parse_integer("0", "x", 1, 64), ParseError);
  EXPECT_THROW(parse_integer("-1", "--threads", 0, 1024), ParseError);
  try {
    parse_integer("1099511627776", "--first-id", 0, 1000000);  // 2^40
    FAIL();
  } catch (const ParseError& e) {
    EXPECT_NE(std::string(e.what()).find("[0, 1000000]"), std::string::npos) << e.what();
  }
}

TEST(ParseUnsigned, WholeSixtyFourBitRange) {
  EXPECT_EQ(parse_unsigned("18446744073709551615", "--seed"), UINT64_MAX);
  EXPECT_EQ(parse_unsigned("+7", "--seed"), 7u);
  for (const char* bad : {"18446744073709551616", "-1", "1.5", "0x10", "", "+"})
    EXPECT_THROW(parse_unsigned(bad, "--seed"), ParseError) << "'" << bad << "'";
}

TEST(JsonInteger, TruncatesNothingAndWrapsNothing) {
  using nlohmann::json;
  EXPECT_EQ(json_integer<int>(json(6), "cols"), 6);
  EXPECT_EQ(json_integer<int>(json(6.0), "cols"), 6);  // a writer's 6.0 is still 6
  EXPECT_EQ(json_integer<int>(json(-3), "x"), -3);
  EXPECT_THROW(json_integer<int>(json(6.5), "cols"), ParseError);
  EXPECT_THROW(json_integer<int>(json(1099511627776LL), "id"), ParseError);  // 2^40: get<int>() gave 0
  EXPECT_THROW(json_integer<int>(json(18446744073709551615ULL), "id"), ParseError);
  EXPECT_THROW(json_integer<int>(json(-1), "id", 0, 100), ParseError);
  EXPECT_THROW(json_integer<unsigned>(json(-1), "n"), ParseError);
  EXPECT_THROW(json_integer<int>(json(1e300), "x"), ParseError);
  EXPECT_THROW(json_integer<int>(json(std::nan("")), "x"), ParseError);
  EXPECT_THROW(json_integer<int>(json("6"), "x"), ParseError);
  EXPECT_THROW(json_integer<int>(json(true), "x"), ParseError);
  EXPECT_THROW(json_integer<int>(json(nullptr), "x"), ParseError);
  EXPECT_EQ(json_integer<std::uint64_t>(json(18446744073709551615ULL), "n"), UINT64_MAX);
}

}  // namespace

// Every writer replaces its output through write_file_replacing (docs/CONVENTIONS.md "Output").
class WriteFileReplacing : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::path(::testing::TempDir()) / ("write-file-" + std::to_string(::getpid()));
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }
  std::filesystem::path dir_;
};

TEST_F(WriteFileReplacing, WritesAndReplacesWholeFiles) {
  const std::string p = path("out.txt");
  skyshade::write_file_replacing(p, "first, longer content\n", "test output");
  skyshade::write_file_replacing(p, "second\n", "test output");
  EXPECT_EQ(skyshade::read_regular_file(p, 1000, "test output"), "second\n");
  EXPECT_FALSE(std::filesystem::exists(p + ".tmp"));
  skyshade::write_file_replacing(p, std::string(), "test output");  // empty is a valid file
  EXPECT_EQ(std::filesystem::file_size(p), 0u);
}

TEST_F(WriteFileReplacing, RefusesWhatARenameWouldSilentlyReplace) {
  const std::string fifo = path("fifo");
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  const auto expect_refused = [](const std::string& p, const std::string& kind) {
    try {
      skyshade::write_file_replacing(p, "x", "test output");
      ADD_FAILURE() << p << " was replaced";
    } catch (const IoError& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find("test output '" + p + "'"), std::string::npos) << what;
      EXPECT_NE(what.find(kind), std::string::npos) << what;
    }
  };
  expect_refused(fifo, "a FIFO");
  expect_refused(dir_.string(), "a directory");
  expect_refused("/dev/full", "a character device");
  struct stat st {};
  ASSERT_EQ(::stat(fifo.c_str(), &st), 0);
  EXPECT_TRUE(S_ISFIFO(st.st_mode));  // still a FIFO
}

TEST_F(WriteFileReplacing, AFailedWriteLeavesTheOldFile) {
  const std::string p = path("kept.txt");
  skyshade::write_file_replacing(p, "old\n", "test output");
  // The temporary's name taken by a directory: the write fails before the rename.
  std::filesystem::create_directories(p + ".tmp");
  EXPECT_THROW(skyshade::write_file_replacing(p, "new\n", "test output"), IoError);
  EXPECT_EQ(skyshade::read_regular_file(p, 1000, "test output"), "old\n");
  EXPECT_TRUE(std::filesystem::is_directory(p + ".tmp"));  // not ours: left alone
  EXPECT_THROW(skyshade::write_file_replacing(path("no-such-dir/x.txt"), "x", "test output"), IoError);
}
